"""The serving index's on-disk contract, shared by its builder (api.index_build) and its query
engine (api.index): the format number, where an index folder lives, BM25 constants, the fts extension.


<data-dir>/api/index-<fingerprint>/, where the fingerprint hashes the warehouse files it was built
from, so a changed warehouse gets a new folder and the old one is never half-overwritten.

- `index.duckdb` (the build's tables, for the operator too): `clips`, one row per primitive,
  numbered `seq` in (source, task, actor, recording, t_start) order; `runs`, the seq range of each
  (source, task, actor); the DuckDB fts extension's index (porter stemmer, English stop words) of
  each distinct (label, objects) text, and `postings`: its terms expanded to clips with the term
  frequency and the clip's text length.
- BM25 statistics are kept **per source** (clips and total text length per source, document
  frequency per term and source) and combined at query time over the sources the caller may see
  only, so no score depends on data the caller is not granted. Each posting carries a code for its
  (tf, length) pair; a query turns the few distinct pairs into integer weights (1e-6 units, Lucene
  idf, k1=1.2, b=0.75) for the caller's statistics, so sums are exact in any order, which keeps
  ranking, and so cursors, stable.
- What the server maps (ClipIndex): `clips.arrow` (rows by seq), `clip_ids.arrow` (sorted, for
  lookups), per-clip codes and per-term postings sorted by seq (`*.npy`).
- `clip_id` is the primitive id in URL-safe base64 without padding.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import duckdb_extension_fts

INDEX_FORMAT = (
    8  # 7: task ids per (source, task), task names (tasks table); 8: refined spans (primitive_scores)
)
BM25_K1 = 1.2
BM25_B = 0.75
WEIGHT_SCALE = 1_000_000
# The columns of clips.arrow, rows by seq.
CLIP_COLUMNS = (
    "seq, clip_id, primitive_id, recording_id, source, task, actor, label, objects, t_start, t_end, "
    "t_start_refined, t_end_refined"
)

FTS_EXTENSION = (
    Path(duckdb_extension_fts.__file__).resolve().parent
    / "extensions"
    / f"v{duckdb.__version__}"
    / "fts.duckdb_extension"
)


def index_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "api"


def index_path(data_dir: str | Path, fingerprint: str) -> Path:
    return index_dir(data_dir) / f"index-{fingerprint}"


def load_fts(con: duckdb.DuckDBPyConnection) -> None:
    if not FTS_EXTENSION.exists():
        raise RuntimeError(f"{FTS_EXTENSION}: the duckdb-extension-fts package lacks the fts extension")
    con.execute(f"LOAD '{FTS_EXTENSION}'")

"""License gates of the exports: which sources an export may include, and the license files it writes.

An export runs with a grant list (the sources a key or the caller accepted, see docs/exports.md).
`check_export_sources` refuses a selected source that is not granted, and a source whose license
does not let us hand converted data (a derivative) to others unless the user keeps the export to
themselves (`local_only`). Every export then carries the licenses of what it includes:
`LICENSES.md` (text summary, URL, what it allows) and `ATTRIBUTION` (one citation per source).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from openego_assets.atomic import atomic_write_text
from schemas.records import LicenseInfo

LICENSES_FILE = "LICENSES.md"
ATTRIBUTION_FILE = "ATTRIBUTION"


class ExportRefused(PermissionError):
    """The export would include a source the caller may not export; nothing was written."""


def may_redistribute(lic: LicenseInfo) -> bool:
    """Whether converted joints (a derivative work) of this source may be handed to others."""
    return lic.derivatives_allowed and lic.redistribution == "allowed"


def allows_text(lic: LicenseInfo) -> str:
    """One line: what the license lets an export's user do."""
    parts = [
        "commercial use allowed" if lic.commercial_use else "non-commercial use only",
        "derivatives allowed" if lic.derivatives_allowed else "no derivatives",
        {
            "allowed": "redistribution allowed with attribution",
            "permission_required": "redistribution needs the dataset owner's permission",
        }.get(lic.redistribution, f"redistribution: {lic.redistribution}"),
    ]
    return "; ".join(parts)


@dataclass(frozen=True)
class ExportGrant:
    """What an export may include: the granted sources, why others are not, local-only or not."""

    granted: frozenset[str]
    refused: Mapping[str, str]  # source -> reason it is not granted
    local_only: bool = False


def check_export_sources(
    selected: Iterable[str], grant: ExportGrant, licenses: Mapping[str, LicenseInfo]
) -> list[str]:
    """The selected sources, sorted, if the export may include all of them; else ExportRefused."""
    wanted = sorted(set(selected))
    problems: list[str] = []
    for src in wanted:
        lic = licenses.get(src)
        if lic is None:
            problems.append(f"{src}: no license facts for this source")
        elif src not in grant.granted:
            problems.append(f"{src}: not granted ({grant.refused.get(src, 'not in the grant list')})")
        elif not may_redistribute(lic) and not grant.local_only:
            problems.append(
                f"{src}: licensed {lic.license_id} ({allows_text(lic)}); converted data may not be "
                "redistributed: pass --local-only to export it for your own use only"
            )
    if problems:
        raise ExportRefused("export refused: " + "; ".join(problems))
    return wanted


def licenses_markdown(
    sources: Iterable[str], licenses: Mapping[str, LicenseInfo], *, local_only: bool
) -> str:
    """LICENSES.md: per included source its license, URL, what it allows and its attribution."""
    lines = [
        "# Licenses of this export",
        "",
        "This export holds hand joints converted by the OpenEgo Platform from the datasets below. "
        "Each dataset's license applies to its part; cite the works listed under Attribution.",
        "",
    ]
    if local_only:
        lines += [
            "**Local use only.** This export includes data whose license does not allow "
            "redistributing derivatives; it was made for the exporter's own use and must not be "
            "shared, published or uploaded.",
            "",
        ]
    for src in sorted(set(sources)):
        lic = licenses[src]
        lines += [
            f"## {src}: {lic.license_id}",
            "",
            f"- License: {lic.license_url}",
            f"- Allows: {allows_text(lic)}",
            f"- Redistribution of this export: {'allowed' if may_redistribute(lic) else 'NOT allowed (local use only)'}",
            f"- Attribution: {lic.attribution}",
        ]
        if lic.notes:
            lines.append(f"- Notes: {lic.notes}")
        lines.append("")
    return "\n".join(lines)


def attribution_text(sources: Iterable[str], licenses: Mapping[str, LicenseInfo]) -> str:
    return "".join(
        f"{src} ({licenses[src].license_id}, {licenses[src].license_url}): {licenses[src].attribution}\n"
        for src in sorted(set(sources))
    )


def write_license_files(
    out_dir: str | Path,
    sources: Iterable[str],
    licenses: Mapping[str, LicenseInfo],
    *,
    local_only: bool,
    prefix: str = "",
) -> list[Path]:
    """Write <prefix>LICENSES.md and <prefix>ATTRIBUTION for the included sources into out_dir.

    A dataset folder gets the plain names; a single file (clips.rrd) gets them beside it, named
    after it (clips.LICENSES.md, clips.ATTRIBUTION). Returns their paths.
    """
    out = Path(out_dir)
    srcs = sorted(set(sources))
    written = []
    for name, text in (
        (LICENSES_FILE, licenses_markdown(srcs, licenses, local_only=local_only)),
        (ATTRIBUTION_FILE, attribution_text(srcs, licenses)),
    ):
        written.append(atomic_write_text(out / f"{prefix}{name}", text))
    return written

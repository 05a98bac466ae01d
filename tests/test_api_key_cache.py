"""The key store's answer cache: a revocation or a new key by another process applies at once."""

from __future__ import annotations

import subprocess
import sys

from api.keys import KeyStore
from openego_assets.licenses import LICENSES


def test_revocation_by_another_process_applies_to_the_next_lookup(tmp_path):
    store = KeyStore.for_data_dir(tmp_path)
    key, info = store.create("a", ["hocap"], LICENSES)
    assert store.authenticate(key).key_id == info.key_id
    calls = []
    real = store._lookup
    store._lookup = lambda h: (calls.append(h), real(h))[1]
    for _ in range(50):
        assert store.authenticate(key).key_id == info.key_id
    assert len(calls) <= 1  # answered from the cache while the store is unchanged
    code = (
        "from api.keys import KeyStore; import sys; "
        f"KeyStore.for_data_dir(sys.argv[1]).revoke({info.key_id!r})"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, timeout=60)
    assert store.authenticate(key) is None  # the very next request
    new_key, _ = KeyStore.for_data_dir(tmp_path).create("b", ["hocap"], LICENSES)
    assert store.authenticate(new_key) is not None
    assert store.authenticate("oek_" + "x" * 40) is None

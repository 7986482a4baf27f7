"""The built-in scenes' cache (spadscan.scenes._cache) and the held import (spadscan.held).

The cache is held to the build itself: every array a ``Scene`` reads, bit for bit,
and the same names, materials and BRDFs, whether the file was just written, read
back, found corrupt or could not be written.
"""

from __future__ import annotations

import signal
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from raycast.brdf import Brdf
from raycast.scene import SceneObject
from spadscan.held import held_import
from spadscan.scenes import _cache as cache
from spadscan.scenes import load_scene


def _built(name: str) -> list[SceneObject]:
    if name == "street":
        from spadscan.scenes.street import build_street

        return build_street()
    from spadscan.scenes.lab import build_lab

    return build_lab()


def _assert_same(objects: tuple[SceneObject, ...], reference: list[SceneObject]) -> None:
    assert len(objects) == len(reference)
    for o, r in zip(objects, reference, strict=True):
        assert (o.name, o.material, o.brdf) == (r.name, r.material, r.brdf)
        for attr in ("vertices", "faces", "face_normals", "triangles"):
            got, want = np.asarray(getattr(o.mesh, attr)), np.asarray(getattr(r.mesh, attr))
            assert got.dtype == want.dtype and got.shape == want.shape, (o.name, attr)
            assert got.tobytes() == want.tobytes(), (o.name, attr)


@pytest.mark.parametrize("name", ["street", "lab"])
def test_a_cached_scene_is_its_build_bit_for_bit(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    path = cache.cache_path(name)
    assert path.parent == tmp_path and not path.exists()
    first = load_scene(name)  # built, then written
    assert path.is_file()
    again = load_scene(name)  # read back
    reference = _built(name)
    _assert_same(first.scene.objects, reference)
    _assert_same(again.scene.objects, reference)
    assert isinstance(again.scene.objects[0].mesh, cache.MeshArrays)
    assert again.object_names == first.object_names and again.source == "built-in"


def test_a_corrupt_or_unwritable_cache_builds_the_scene(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    path = cache.cache_path("lab")
    path.write_bytes(b"not an npz file")
    _assert_same(load_scene("lab").scene.objects, _built("lab"))
    assert cache._read(path) is not None  # written again, whole
    blocked = tmp_path / "a_file"
    blocked.write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocked))  # a folder that cannot be made
    _assert_same(load_scene("lab").scene.objects, _built("lab"))
    assert not cache.cache_path("lab").exists()


def test_the_cache_key_follows_the_scene_source_and_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    street, lab = cache.cache_path("street"), cache.cache_path("lab")
    assert street != lab
    monkeypatch.setattr(cache.np, "__version__", "0.0.0")
    assert cache.cache_path("street") != street


def test_a_scene_whose_brdf_is_not_its_materials_is_not_cached() -> None:
    o = _built("lab")[0]
    assert cache._cacheable([o])
    other = Brdf(diffuse=0.5)
    assert other != o.brdf
    assert not cache._cacheable([SceneObject(o.name, o.mesh, other, o.material)])


def test_a_signal_during_a_held_import_is_raised_after_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What trimesh's import needs: a Ctrl-C during the import is not seen by it, and is
    raised once the module is whole."""
    (tmp_path / "_held_probe.py").write_text(
        textwrap.dedent(
            """
            import os, signal
            os.kill(os.getpid(), signal.SIGINT)
            DONE = True
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "_held_probe", raising=False)
    # Python's own handler, as in a terminal (a suite run as a script's background job
    # inherits SIGINT ignored, which signals_held leaves ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            held_import("_held_probe")
        assert sys.modules["_held_probe"].DONE  # the import ran to its end
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    finally:
        signal.signal(signal.SIGINT, previous)

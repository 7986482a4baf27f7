"""The built-in scenes' cache (spadscan.scenes._cache) and the held import (spadscan.held).

The cache is held to the build itself: every array a ``Scene`` reads, bit for bit,
and the same names, materials and BRDFs, whether the file was just written, read
back, found corrupt or could not be written.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from raycast.brdf import Brdf
from raycast.scene import SceneObject
from spadscan.held import held_import
from spadscan.scenes import _cache as cache
from spadscan.scenes import load_scene


def _built(name: str) -> Sequence[SceneObject]:
    if name == "street":
        from spadscan.scenes.street import build_street

        return build_street()
    from spadscan.scenes.lab import build_lab

    return build_lab()


def _assert_same(objects: Sequence[SceneObject], reference: Sequence[SceneObject]) -> None:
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


def _age(path: Path, seconds: float) -> None:
    """Set ``path``'s modification time ``seconds`` into the past (a link itself)."""
    t = time.time() - seconds
    os.utime(path, (t, t), follow_symlinks=False)


def test_writing_a_scene_deletes_its_stale_entries_and_nothing_else(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    old = cache.STALE_AFTER_S + 60.0
    stale = tmp_path / f"scene_lab.{'a' * 20}.npz"  # an older key of lab's
    orphan = tmp_path / f".scene_lab.{'b' * 20}.npz.4242.0123abcd"  # a killed run's temporary
    young = tmp_path / f"scene_lab.{'c' * 20}.npz"  # another key's, just written
    kept = [
        young,
        tmp_path / f"scene_street.{'a' * 20}.npz",  # another scene's
        tmp_path / f"scene_lab2.{'a' * 20}.npz",
        tmp_path / f"scene_lab.{'a' * 20}.npz.bak",
        tmp_path / f"scene_lab.{'a' * 19}.npz",
        tmp_path / f"scene_lab.{'A' * 20}.npz",
        tmp_path / "notes.txt",
    ]
    for p in (stale, orphan, *kept):
        p.write_bytes(b"x")
        if p is not young:
            _age(p, old)
    folder = tmp_path / f"scene_lab.{'d' * 20}.npz"  # a folder named as an entry
    folder.mkdir()
    _age(folder, old)
    outside = tmp_path / "outside"
    outside.write_bytes(b"y")
    link = tmp_path / f"scene_lab.{'e' * 20}.npz"  # a link named as an entry
    link.symlink_to(outside)
    _age(link, old)
    _age(outside, old)
    kept += [folder, link, outside]

    path = cache.cache_path("lab")
    _assert_same(load_scene("lab").scene.objects, _built("lab"))  # built, written, swept
    assert not stale.exists() and not orphan.exists()
    assert all(p.exists() for p in kept) and outside.read_bytes() == b"y"
    assert sorted(tmp_path.iterdir()) == sorted([path, *kept])
    assert cache._read(path) is not None


def test_a_read_keeps_its_entry_from_another_keys_writer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two installs sharing one folder: an entry in use is not stale to the other's sweep,
    one unused for STALE_AFTER_S is."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    path = cache.cache_path("lab")
    objects = list(load_scene("lab").scene.objects)
    other = tmp_path / f"scene_lab.{'f' * 20}.npz"
    assert other != path
    _age(path, cache.STALE_AFTER_S + 60.0)
    assert cache._read(path) is not None  # a read: its time is now
    cache._write(other, objects)
    assert path.is_file() and other.is_file()
    _age(path, cache.STALE_AFTER_S + 60.0)  # then unused for longer than that
    cache._write(other, objects)
    assert not path.exists() and cache._read(other) is not None


def test_runs_that_build_at_once_get_the_scene_and_leave_one_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Four threads miss an empty cache together, build, write and sweep at once (a stale
    entry to delete); others read while it is rewritten. Each gets the build bit for bit."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    stale = tmp_path / f"scene_lab.{'a' * 20}.npz"
    stale.write_bytes(b"x")
    _age(stale, cache.STALE_AFTER_S + 60.0)
    reference = _built("lab")
    n = 4
    barrier = threading.Barrier(n, timeout=60)

    def build() -> Sequence[SceneObject]:
        barrier.wait()  # every thread has missed the cache before any writes
        return _built("lab")

    def run(_: int) -> list[list[SceneObject]]:
        got = [list(cache.cached_objects("lab", build))]
        for _ in range(5):  # read, or build and write again if it was mid-replace
            got.append(list(cache.cached_objects("lab", _built_lab)))
            cache._write(cache.cache_path("lab"), got[-1])
        return got

    with ThreadPoolExecutor(n) as pool:
        results = list(pool.map(run, range(n)))
    for got in results:
        for objects in got:
            _assert_same(objects, reference)
    path = cache.cache_path("lab")
    assert list(tmp_path.iterdir()) == [path]  # no temporary left, the stale entry gone
    _assert_same(cache._read(path) or (), reference)


def _built_lab() -> Sequence[SceneObject]:
    return _built("lab")


_RACE = """
import hashlib, os, sys, time
from pathlib import Path
from spadscan.scenes import _cache as cache
from spadscan.scenes.lab import build_lab

folder, me = Path(sys.argv[1]), sys.argv[2]

def build():
    (folder / f"ready_{me}").write_text("")  # then wait for the other: both missed the cache
    end = time.monotonic() + 60
    while len(list(folder.glob("ready_*"))) < 2 and time.monotonic() < end:
        time.sleep(0.01)
    return build_lab()

h = hashlib.sha256()
for o in cache.cached_objects("lab", build):
    h.update(repr((o.name, o.material, o.brdf)).encode())
    for a in (o.mesh.vertices, o.mesh.faces, o.mesh.face_normals, o.mesh.triangles):
        h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
print(h.hexdigest())
"""


def _digest(objects: Sequence[SceneObject]) -> str:
    h = hashlib.sha256()
    for o in objects:
        h.update(repr((o.name, o.material, o.brdf)).encode())
        for attr in ("vertices", "faces", "face_normals", "triangles"):
            a = np.asarray(getattr(o.mesh, attr))
            h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def test_two_processes_on_an_empty_cache_both_get_the_scene(tmp_path: Path) -> None:
    cache_dir = tmp_path / "cache"
    sync = tmp_path / "sync"
    sync.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _RACE, str(sync), str(i)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    assert len(list(sync.iterdir())) == 2  # both built: neither found a file
    want = _digest([cache._as_arrays(o) for o in _built("lab")])
    assert [out.strip() for out, _ in outs] == [want, want]
    # the folder also holds numba's caches: the scene's files are all that name it
    files = [f for f in cache_dir.iterdir() if "scene_" in f.name]
    assert files == [cache_dir / cache.cache_path("lab").name]
    assert _digest(cache._read(files[0]) or []) == want

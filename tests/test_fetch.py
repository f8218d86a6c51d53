"""`jaxcuts fetch` against a tiny wheel built here (pip really runs, offline: --no-index)."""

import dataclasses
import hashlib
import zipfile

import pytest

import jaxcuts as jc
from jaxcuts._fetch import ASSETS, Asset, FetchError, asset_path, cache_dir, cli, fetch, list_assets

OBJ = b"mtllib thing.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl m\nf 1 2 3\n"
MTL = b"newmtl m\nKd 0.5 0.5 0.5\n"
PKG = "jaxcutsfakeassets"


def _wheel(folder, version="1.0", obj=OBJ):
    """A minimal pure-Python wheel with two data files; pip download accepts it."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{PKG}-{version}-py3-none-any.whl"
    info = f"{PKG}-{version}.dist-info"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{PKG}/__init__.py", "")
        z.writestr(f"{PKG}/data/thing.obj", obj)
        z.writestr(f"{PKG}/data/thing.mtl", MTL)
        z.writestr(f"{info}/METADATA", f"Metadata-Version: 2.1\nName: {PKG}\nVersion: {version}\n")
        z.writestr(f"{info}/WHEEL", "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
                                    "Tag: py3-none-any\n")
        z.writestr(f"{info}/RECORD", "")
    return path


def _asset(obj_sha=None):
    files = ((f"{PKG}/data/thing.obj", obj_sha or hashlib.sha256(OBJ).hexdigest(), len(OBJ)),
             (f"{PKG}/data/thing.mtl", hashlib.sha256(MTL).hexdigest(), len(MTL)))
    return Asset("thing", PKG, "1.0", files, f"{PKG}/data/", "thing.obj", "MIT", "a triangle")


def test_fetch_extracts_verifies_and_is_idempotent(tmp_path):
    links = tmp_path / "wheels"
    _wheel(links)
    reg = {"thing": _asset()}
    cache = tmp_path / "cache"
    paths = fetch("thing", cache_dir=cache, progress=False, find_links=links, registry=reg)
    assert paths == {"thing": cache / "thing" / "thing.obj"}
    assert paths["thing"].read_bytes() == OBJ
    assert (cache / "thing" / "thing.mtl").read_bytes() == MTL
    assert asset_path("thing", "thing.mtl", cache_dir=cache, registry=reg) == cache / "thing" / "thing.mtl"
    [row] = list_assets(cache, registry=reg)
    assert row["cached"] and row["size"] == len(OBJ) + len(MTL) and row["package"] == f"{PKG}==1.0"
    # Idempotent: with the wheel gone, a second fetch must not need pip at all.
    for w in links.iterdir():
        w.unlink()
    assert fetch(["thing"], cache_dir=cache, progress=False, find_links=links, registry=reg) == paths
    # Nothing but the asset folder is left in the cache (no temporary folders).
    assert sorted(p.name for p in cache.iterdir()) == ["thing"]
    # force=True really downloads again: with no wheel it now fails, and the cache is untouched.
    with pytest.raises(FetchError, match="could not download"):
        fetch("thing", cache_dir=cache, progress=False, force=True, find_links=links, registry=reg)
    assert paths["thing"].read_bytes() == OBJ


def test_required_assets_come_along(tmp_path):
    links = tmp_path / "wheels"
    _wheel(links)
    base = _asset()
    mtl = (base.files[1],)
    reg = {"thing": dataclasses.replace(base, requires=("material",)),
           "material": dataclasses.replace(base, name="material", files=mtl, main="thing.mtl")}
    paths = fetch("thing", cache_dir=tmp_path / "c", progress=False, find_links=links, registry=reg)
    assert list(paths) == ["thing", "material"]
    assert paths["material"].read_bytes() == MTL
    assert ASSETS["monastery"].requires == ("sky_autumn",)


def test_corrupted_cache_is_fetched_again(tmp_path):
    links = tmp_path / "wheels"
    _wheel(links)
    reg = {"thing": _asset()}
    cache = tmp_path / "cache"
    path = fetch("thing", cache_dir=cache, progress=False, find_links=links, registry=reg)["thing"]
    path.write_bytes(OBJ.replace(b"v 0 0 0", b"v 9 9 9"))  # same size, other bytes
    fetch("thing", cache_dir=cache, progress=False, find_links=links, registry=reg)
    assert path.read_bytes() == OBJ


def test_checksum_mismatch_is_an_error_and_caches_nothing(tmp_path):
    links = tmp_path / "wheels"
    _wheel(links, obj=OBJ.replace(b"v 1 0 0", b"v 2 0 0"))  # not the file the registry knows
    reg = {"thing": _asset()}
    cache = tmp_path / "cache"
    with pytest.raises(FetchError, match=r"checksum of .*thing.obj .* differs"):
        fetch("thing", cache_dir=cache, progress=False, find_links=links, registry=reg)
    assert not (cache / "thing").exists()
    assert [p.name for p in cache.iterdir()] == []
    with pytest.raises(jc.SceneError, match="run `jaxcuts fetch thing`"):
        asset_path("thing", cache_dir=cache, registry=reg)


def test_unreachable_index_gives_one_line_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FetchError) as info:
        fetch("thing", cache_dir=tmp_path / "c", progress=False, find_links=tmp_path / "empty",
              registry={"thing": _asset()})
    msg = str(info.value)
    assert "\n" not in msg and f"{PKG}==1.0" in msg and "No matching distribution" in msg


def test_missing_and_unknown_assets(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXCUTS_CACHE", str(tmp_path / "envcache"))
    assert cache_dir() == tmp_path / "envcache"
    with pytest.raises(jc.SceneError,
                       match=r"asset 'monastery' is not in the cache .*: run `jaxcuts fetch monastery`"):
        asset_path("monastery")
    with pytest.raises(jc.SceneError, match="unknown asset 'nope'"):
        asset_path("nope")
    with pytest.raises(FetchError, match="unknown asset"):
        fetch("nope", progress=False)
    assert not any(row["cached"] for row in list_assets())


def test_registry_is_complete():
    assert {"monastery", "dragon", "bunny", "icecream", "sky_autumn", "sky_default", "luxball"} <= set(ASSETS)
    for a in ASSETS.values():
        assert a.files and a.licence
        for member, digest, size in a.files:
            assert member.startswith(a.root) and len(digest) == 64 and size > 0
        if a.main is not None:
            assert a.root + a.main in {m for m, _, _ in a.files}


def test_cli_list(tmp_path, capsys):
    assert cli(["--list", "--cache-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "monastery" in out and "missing" in out and "pybullet==3.2.7" in out

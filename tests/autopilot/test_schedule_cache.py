"""The gain-schedule cache holds data only, under names of its own.

Every test points ``autopilot.design.schedule.CACHE_DIR`` at a fresh folder deep inside ``tmp_path``,
so paths that climb out of it (``../..``) still land inside ``tmp_path`` where the test can look.
"""
from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

import autopilot.design.schedule as schedule
from autopilot.config import autopilot_params
from autopilot.fly import fly
from sitl.physics.params import PARAMS_DIR
from sitl.physics.vehicle import load_vehicle
from sitl.physics.wind import Wind

ENTRY = re.compile(r"(schedule|trims)-[0-9a-f]{20}\.npz")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "home" / "user" / "cache"
    d.parent.mkdir(parents=True)          # the cache folder itself is made by the code under test
    monkeypatch.setattr(schedule, "CACHE_DIR", d)
    return d


def _files(root: Path) -> set:
    return {p for p in root.rglob("*")}


def _same(a, b):
    """Field by field, arrays bit for bit (bytes, dtype, shape, layout), everything else by type and value."""
    assert type(a) is type(b)
    for f in a.__dataclass_fields__:
        x, y = getattr(a, f), getattr(b, f)
        assert type(x) is type(y), f
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y), f
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), f
            assert x.flags.c_contiguous == y.flags.c_contiguous, f
        else:
            assert x == y, f


class Marker:
    """Unpickling this creates ``path``: a pickle that runs code."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _evil_pickle(marker: Path) -> bytes:
    return pickle.dumps(Marker(marker))


def test_the_evil_pickle_runs_code_when_unpickled(tmp_path):
    """The test payload does what it should (so the tests below could see it run)."""
    marker = tmp_path / "ran"
    pickle.loads(_evil_pickle(marker)).close()
    assert marker.exists()


@pytest.mark.parametrize("name", ["hybrid_quadrotor", "hybrid_plane"])
def test_round_trip_gives_the_same_gain_sets_and_trims(cache, name):
    v = load_vehicle(name)
    p = autopilot_params(v)
    fresh = schedule.design_schedule(v, p, use_cache=False)
    trims = schedule.reference_trims(v, p, use_cache=False)
    stored = schedule.design_schedule(v, p)             # computed and written
    schedule.reference_trims(v, p)
    assert {f.name for f in cache.iterdir()} == ({f"schedule-{schedule._fingerprint(v, p)}.npz"}
                                                 | ({f"trims-{schedule._fingerprint(v, p)}.npz"} if trims else set()))
    loaded = schedule.design_schedule(v, p)             # read back
    assert len(fresh) == len(stored) == len(loaded) == len(p.gain_sets)
    for a, b, c in zip(fresh, stored, loaded):
        _same(a, b)
        _same(a, c)
    again = schedule.reference_trims(v, p)
    assert len(again) == len(trims) == len(p.trim_speeds_mps)
    for (s0, x0, u0), (s1, x1, u1) in zip(trims, again):
        assert type(s0) is type(s1) and s0 == s1
        assert x0.tobytes() == x1.tobytes() and u0.tobytes() == u1.tobytes() and x1.dtype == np.float64


def test_a_flight_from_the_cache_is_the_same_flight(cache, monkeypatch):
    """The tail-sitter (gain sets, reference trims and their climb slopes) flies a forward leg from
    a designed schedule, then from the cache alone (designing is made to fail): the same flight,
    bit for bit."""
    first = fly("hybrid_quadrotor", [0, 0, -30], [[0, -60, -30]], duration_s=12)
    assert sorted(f.name.split("-")[0] for f in cache.glob("*.npz")) == ["climb", "schedule", "trims"]

    def no_design(*a, **k):
        raise AssertionError("designed again: the cache was not used")
    monkeypatch.setattr(schedule, "design_gain_set", no_design)
    monkeypatch.setattr("autopilot.design.trim.trim", no_design)
    second = fly("hybrid_quadrotor", [0, 0, -30], [[0, -60, -30]], duration_s=12)
    assert "forward" in first.regimes or "transition" in first.regimes
    assert first.x.shape == second.x.shape and first.x.tobytes() == second.x.tobytes()
    assert first.u.tobytes() == second.u.tobytes() and first.phases == second.phases


def _vehicle_named(tmp_path, name: str):
    """A vehicle file of the quadplane whose ``name`` is ``name`` (as a hostile file would have it)."""
    text = (PARAMS_DIR / "vehicles" / "hybrid_plane.toml").read_text()
    text, n = re.subn(r'(?m)^name = "hybrid_plane"$', f"name = {name!r}".replace("'", '"'), text)
    assert n == 1
    path = tmp_path / "vehicles" / "hostile.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    v = load_vehicle(str(path))
    assert v.params.name == name
    return v


@pytest.mark.parametrize("name", ["/tmp/x/evil", "ABS", "../../evil"])
def test_a_vehicle_name_cannot_steer_the_cache(cache, tmp_path, name):
    """A vehicle named like a path writes only ``<kind>-<hash>.npz`` into the cache folder, and a pickle
    planted where the old cache would have looked for it (outside the folder, too) is never loaded."""
    if name == "ABS":
        name = str(tmp_path / "x" / "evil")            # an absolute path this test can watch
    v = _vehicle_named(tmp_path, name)
    p = autopilot_params(v)
    key = schedule._fingerprint(v.with_wind(Wind.calm()), p)
    marker = tmp_path / "pickle-ran"
    # where the pickle cache put this vehicle's designs: CACHE_DIR / f"{name}-{key}.pkl"
    old = schedule.CACHE_DIR / f"{name}-{key}.pkl"
    inside = schedule.CACHE_DIR.resolve() in Path(os.path.abspath(old)).parents
    if name.startswith("/tmp/x/"):
        assert not inside and old == Path(f"{name}-{key}.pkl")   # outside, where we may not plant it
    else:
        assert not inside and tmp_path in Path(os.path.abspath(old)).parents
        old.parent.mkdir(parents=True, exist_ok=True)
        old.write_bytes(_evil_pickle(marker))
    before = _files(tmp_path)
    sets = schedule.design_schedule(v, p)
    again = schedule.design_schedule(v, p)
    assert not marker.exists()
    assert [s.name for s in sets] == [s.name for s in again] == [g.name for g in p.gain_sets]
    created = _files(tmp_path) - before
    assert created and all(schedule.CACHE_DIR in f.parents or f == schedule.CACHE_DIR for f in created), created
    assert {f.name for f in schedule.CACHE_DIR.iterdir()} == {f"schedule-{key}.npz"}
    assert not Path(f"/tmp/x/evil-{key}.pkl").exists() and not Path(f"/tmp/x/evil-{key}.npz").exists()


@pytest.mark.parametrize("plant", ["old-name", "new-name-raw-pickle", "new-name-object-array"])
def test_a_planted_pickle_is_never_loaded(cache, tmp_path, plant):
    """A pickle in the cache, under the old name or the new one, raw or inside an .npz as an object
    array, is never unpickled: the schedule is designed again and the entry overwritten with data."""
    v = load_vehicle("hybrid_plane")
    p = autopilot_params(v)
    key = schedule._fingerprint(v.with_wind(Wind.calm()), p)
    marker = tmp_path / "pickle-ran"
    cache.mkdir()
    new = cache / f"schedule-{key}.npz"
    if plant == "old-name":
        (cache / f"hybrid_plane-{key}.pkl").write_bytes(_evil_pickle(marker))
    elif plant == "new-name-raw-pickle":
        new.write_bytes(_evil_pickle(marker))
    else:
        payload = np.empty(1, dtype=object)
        payload[0] = Marker(marker)
        np.savez(new, structure=np.array("{}"), payload=payload)
    fresh = schedule.design_schedule(v, p, use_cache=False)
    got = schedule.design_schedule(v, p)
    assert not marker.exists()
    for a, b in zip(fresh, got):
        _same(a, b)
    # the entry is now the data written for this key, and it is what is read back
    loaded = schedule._load(new, "schedule", key, v, p)
    for a, b in zip(fresh, loaded):
        _same(a, b)
    assert not marker.exists()


def _rewrite(path: Path, **changes):
    """Rewrite an .npz entry with some members changed (None: removed)."""
    with np.load(path, allow_pickle=False) as z:
        members = {n: z[n] for n in z.files}
    for k, val in changes.items():
        if val is None:
            members.pop(k)
        else:
            members[k] = val
    with open(path, "wb") as fh:
        np.savez(fh, **members)


def _corrupt(path: Path, how: str, key: str):
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[:len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "garbage":
        path.write_bytes(os.urandom(len(data)))
    elif how == "flipped":          # one byte inside a member: the zip CRC check fails
        b = bytearray(data)
        b[len(b) // 2] ^= 0xFF
        path.write_bytes(bytes(b))
    elif how == "bad-json":
        _rewrite(path, structure=np.array('{"format": "hybrid-vtol-sitl cache", "items": ['))
    elif how == "json-not-an-object":
        _rewrite(path, structure=np.array("[1, 2, 3]"))
    elif how == "foreign-key":          # an entry of another fingerprint, copied under this name
        with np.load(path, allow_pickle=False) as z:
            text = str(z["structure"][()])
        _rewrite(path, structure=np.array(text.replace(key, "0" * len(key))))
    elif how == "missing-array":
        _rewrite(path, **{"0.K": None})
    elif how == "wrong-dtype":
        with np.load(path, allow_pickle=False) as z:
            k = z["0.K"]
        _rewrite(path, **{"0.K": k.astype(np.float32)})
    elif how == "wrong-shape":
        with np.load(path, allow_pickle=False) as z:
            k = z["0.K"]
        _rewrite(path, **{"0.K": k[:, :-1]})
    elif how == "fifo":                 # reading it would block until someone writes
        path.unlink()
        os.mkfifo(path)
    elif how == "not-an-npz":
        with open(path, "wb") as fh:
            np.save(fh, np.zeros(3))
    else:
        raise ValueError(how)


@pytest.mark.parametrize("how", ["truncated", "empty", "garbage", "flipped", "bad-json", "json-not-an-object",
                                 "foreign-key", "missing-array", "wrong-dtype", "wrong-shape", "not-an-npz",
                                 "fifo"])
def test_a_corrupt_entry_is_recomputed_and_overwritten(cache, how):
    v = load_vehicle("hybrid_plane")
    p = autopilot_params(v)
    key = schedule._fingerprint(v.with_wind(Wind.calm()), p)
    fresh = schedule.design_schedule(v, p)
    path = cache / f"schedule-{key}.npz"
    good = path.read_bytes()
    _corrupt(path, how, key)
    assert not path.is_file() if how == "fifo" else path.read_bytes() != good
    with pytest.raises(schedule._CacheMiss):
        schedule._load(path, "schedule", key, v, p)
    got = schedule.design_schedule(v, p)
    for a, b in zip(fresh, got):
        _same(a, b)
    for a, b in zip(fresh, schedule._load(path, "schedule", key, v, p)):      # overwritten with a good entry
        _same(a, b)
    assert {f.name for f in cache.iterdir()} == {path.name}                  # no temporary files left


def test_a_corrupt_trims_entry_is_recomputed(cache):
    v = load_vehicle("hybrid_quadrotor")
    p = autopilot_params(v)
    key = schedule._fingerprint(v.with_wind(Wind.calm()), p)
    fresh = schedule.reference_trims(v, p)
    path = cache / f"trims-{key}.npz"
    _rewrite(path, **{"0.x": None})
    got = schedule.reference_trims(v, p)
    assert [(s, x.tobytes(), u.tobytes()) for s, x, u in got] == [(s, x.tobytes(), u.tobytes()) for s, x, u in fresh]
    assert len(schedule._load(path, "trims", key, v, p)) == len(p.trim_speeds_mps)


def test_an_unwritable_cache_is_no_error(tmp_path, monkeypatch):
    """A cache folder that cannot be created (a file is in its place): the schedule is designed anyway."""
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(schedule, "CACHE_DIR", tmp_path / "file" / "cache")
    v = load_vehicle("hybrid_plane")
    sets = schedule.design_schedule(v, autopilot_params(v))
    assert len(sets) == len(autopilot_params(v).gain_sets)


def test_the_numba_cache_folder_is_named_by_a_hash_only(tmp_path, monkeypatch):
    from sitl import _jit
    monkeypatch.setenv("HYBRID_SITL_CACHE", str(tmp_path))
    d = Path(_jit._source_cache_dir())
    assert d.parent == tmp_path and re.fullmatch(r"numba-[0-9a-f]{16}", d.name)


@pytest.mark.parametrize("name", ["hybrid_plane", "hybrid_quadrotor"])
def test_the_designs_do_not_depend_on_the_blas_thread_pool(name):
    """A multithreaded OpenBLAS sums in another order: the gains and trims designed with the
    machine's cores differed in their last bits from the campaign workers' one-thread designs,
    and the cache kept whichever a process wrote first.  The designs run with one thread."""
    from threadpoolctl import threadpool_limits

    v = load_vehicle(name)
    p = autopilot_params(v)

    def designs():
        sets = schedule.design_schedule(v, p, use_cache=False)
        trims = schedule.reference_trims(v, p, use_cache=False)
        return [gs.K.tobytes() + gs.x_trim.tobytes() for gs in sets] + [x.tobytes() + u.tobytes() for _, x, u in trims]
    with threadpool_limits(limits=max(2, os.cpu_count() or 2)):
        many = designs()
    with threadpool_limits(limits=1):
        one = designs()
    assert many == one

"""Model files: data only (format v3: JSON state and .npy arrays behind a class allow-list),
exact round trips, hostile and old files refused without running them, writes that cannot tear, and `fit` refusing to
overwrite its own campaign."""

import io
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from synthetic import synthetic_dataset

from btmg_oc import BtmgError
from btmg_oc.cli import main
from btmg_oc.files import atomic_open, atomic_write_bytes
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import Direct, NearestNeighbor, PerF, RewardGP, load_model, persistence, read_header, save_model
from btmg_oc.perf.methods import CAMPAIGN_METHODS, MethodSet, fit_methods
from btmg_oc.perf.persistence import TRUSTED_TYPES, load_methods

REPO = Path(__file__).resolve().parents[1]
VARIATIONS = np.array([[0.3, 0.7], [0.0, 0.0], [1.0, 0.5], [0.62, 0.11]])


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "btmg_oc.cli", *args], capture_output=True, text=True, timeout=120, cwd=REPO
    )


@pytest.fixture(scope="module")
def small():
    return synthetic_dataset(n_variations=5, n_random=20, n_local=20)


@pytest.fixture(scope="module")
def fitted(small):
    """Every campaign method of the registry, plus PerF with the RBF kernel, PerF with its reward
    GP on the rank-warped feasible trials and more nearest-θ* starts, and PerF on data that is all
    feasible (a single-class SVM: no SVC inside)."""
    methods = fit_methods(small, CAMPAIGN_METHODS)
    methods.models["perf-rbf"] = PerF(reward_model=RewardGP(kernel="rbf")).fit(small)
    methods.models["perf-feasible"] = PerF(reward_targets="feasible", reward_warp="rank", n_nearest=5).fit(small)
    table = small.table.assign(feasible=True)
    all_feasible = Dataset.from_table(
        small.task, small.variation_names, small.theta_names, table, small.variation_bounds, small.theta_bounds
    )
    methods.models["perf-one-class"] = PerF().fit(all_feasible)
    assert methods.models["perf-one-class"].feasibility_model_.svc_ is None
    return methods


@pytest.fixture(scope="module")
def saved(fitted, tmp_path_factory):
    return save_model(fitted, tmp_path_factory.mktemp("models") / "m.model")


def _nn_file(small, path: Path) -> Path:
    return save_model(NearestNeighbor().fit(small), path)


def _split(path: Path) -> tuple[dict, bytes]:
    """(header, payload) of a model file, as written."""
    magic, header, payload = path.read_bytes().split(b"\n", 2)
    assert magic + b"\n" == persistence._MAGIC
    return json.loads(header), payload


def _write(path: Path, header: dict, payload: bytes) -> Path:
    """A model file with `header` (its payload size and checksum made to match `payload`)."""
    import hashlib

    meta = {"encoding": "btmg-oc state v1", "bytes": len(payload), "sha256": hashlib.sha256(payload).hexdigest()}
    path.write_bytes(persistence._MAGIC + json.dumps(dict(header, payload=meta)).encode() + b"\n" + payload)
    return path


# ------------------------------------------------------------------------- round trip


def test_every_method_round_trips_exactly(fitted, saved):
    loaded = load_methods(saved, task="synthetic")
    assert isinstance(loaded, MethodSet) and loaded is not fitted
    assert set(CAMPAIGN_METHODS) <= set(loaded.models) and list(loaded.models) == list(fitted.models)
    assert (loaded.task_, loaded.fit_times, loaded.n_train, loaded.shared) == (
        fitted.task_,
        fitted.fit_times,
        fitted.n_train,
        fitted.shared,
    )
    # perf-smooth took perf's fitted models: they stay one object, stored once
    assert loaded.get("perf-smooth").surrogate_ is loaded.get("perf").surrogate_
    # a file keeps PerF's models as their expansions, not the scikit-learn estimators
    assert not hasattr(loaded.get("perf"), "reward_model_") and hasattr(fitted.get("perf"), "reward_model_")
    rng = np.random.default_rng(1)
    theta = rng.random((30, 2))
    for name, model in fitted.models.items():
        other = loaded.get(name)
        assert type(other) is type(model) and other.get_params(deep=False).keys() == model.get_params(deep=False).keys()
        if isinstance(model, PerF):
            assert (other.reward_targets, other.n_nearest, other.reward_warp) == (
                model.reward_targets,
                model.n_nearest,
                model.reward_warp,
            ), name
            warp = model.surrogate_.warp
            assert (warp is None and other.surrogate_.warp is None) or np.array_equal(warp, other.surrogate_.warp), name
        for v in VARIATIONS:
            a, b = model.query(v), other.query(v)
            assert np.array_equal(a.theta, b.theta), name
            assert (a.predicted_reward, a.predicted_feasible, a.margin, a.surrogate, a.method) == (
                b.predicted_reward,
                b.predicted_feasible,
                b.margin,
                b.surrogate,
                b.method,
            ), name
            if isinstance(model, PerF):
                for x, y in zip(model.predict_reward(theta, v, return_std=True), other.predict_reward(theta, v, True)):
                    assert np.array_equal(x, y), name
                assert np.array_equal(model.margin(theta, v), other.margin(theta, v)), name
                assert np.array_equal(model.surrogate(theta, v), other.surrogate(theta, v)), name
        if isinstance(model, Direct):
            assert np.array_equal(model.gp_.predict(theta), other.gp_.predict(theta))


def test_the_header_carries_format_task_class_spaces_and_versions(fitted, saved):
    import sklearn

    header = read_header(saved)
    assert header["format"] == "btmg-oc model v3" == persistence.FORMAT
    assert (header["class"], header["task"], header["methods"]) == ("MethodSet", "synthetic", list(fitted.models))
    assert header["spaces"] == {
        "variation": [{"name": "a", "lower": 0.0, "upper": 1.0}, {"name": "b", "lower": 0.0, "upper": 1.0}],
        "theta": [{"name": "x", "lower": 0.0, "upper": 1.0}, {"name": "y", "lower": 0.0, "upper": 1.0}],
    }
    assert header["versions"]["btmg-oc"] == "0.1.0" and header["versions"]["scikit-learn"] == sklearn.__version__
    # the rest of the file is a zip of JSON and arrays whose every class is on the allow-list
    _, payload = _split(saved)
    names = zipfile.ZipFile(io.BytesIO(payload)).namelist()
    assert names[0] == "state.json" and names[1:] == [f"arrays/{i}.npy" for i in range(len(names) - 1)]
    state = json.loads(zipfile.ZipFile(io.BytesIO(payload)).read("state.json"))
    assert state["type"] == "btmg_oc.perf.methods.MethodSet" and persistence._untrusted(state) == []
    # the same model gives the same bytes
    assert save_model(fitted, saved.with_name("again.model")).read_bytes() == saved.read_bytes()


def test_the_allow_list_names_importable_classes():
    import importlib

    for name in TRUSTED_TYPES:
        module, _, cls = name.rpartition(".")
        assert isinstance(getattr(importlib.import_module(module), cls), type), name


# ------------------------------------------------------------------------- bad files


def test_bad_files_and_wrong_tasks(small, saved, tmp_path):
    with pytest.raises(BtmgError, match="fitted for task 'synthetic', not 'push'"):
        load_model(saved, task="push")
    (tmp_path / "foreign.model").write_bytes(b"\x80\x04not ours")
    with pytest.raises(BtmgError, match="not a btmg-oc model file"):
        load_model(tmp_path / "foreign.model")
    with pytest.raises(BtmgError, match="no such file"):
        load_model(tmp_path / "none.model")
    data = saved.read_bytes()
    for cut in (20, len(data) // 2, len(data) - 1):  # in the header, in the payload, its last byte
        (tmp_path / "cut.model").write_bytes(data[:cut])
        with pytest.raises(BtmgError, match=r"cut\.model'.*corrupted"):
            load_model(tmp_path / "cut.model")
    flipped = bytearray(data)
    flipped[-100] ^= 1
    (tmp_path / "flipped.model").write_bytes(bytes(flipped))
    with pytest.raises(BtmgError, match="corrupted .the model data does not match the header's SHA-256"):
        load_model(tmp_path / "flipped.model")
    with pytest.raises(BtmgError, match="method: expected one of the fitted methods"):
        load_methods(saved).get("magic")


def test_format_class_and_kind_are_checked(small, tmp_path):
    bare = _nn_file(small, tmp_path / "bare.model")
    header, payload = _split(bare)
    old = _write(tmp_path / "v0.model", dict(header, format="btmg-oc model v0"), payload)
    with pytest.raises(BtmgError, match=r"v0\.model'.*format 'btmg-oc model v0', expected 'btmg-oc model v3'"):
        load_model(old)
    mislabelled = _write(tmp_path / "mislabelled.model", dict(header, **{"class": "MethodSet"}), payload)
    with pytest.raises(BtmgError, match="corrupted .the header names a MethodSet, the file holds a NearestNeighbor"):
        load_model(mislabelled)
    retasked = _write(tmp_path / "retasked.model", dict(header, task="push"), payload)
    with pytest.raises(BtmgError, match="corrupted .the header's task or spaces differ from the model's"):
        load_model(retasked)
    # a bare saved model where a fitted set (what `btmg-oc fit` writes) is expected
    assert isinstance(load_model(bare, expected=NearestNeighbor), NearestNeighbor)
    with pytest.raises(BtmgError, match=r"bare\.model'.*holds a NearestNeighbor, expected a MethodSet"):
        load_methods(bare)
    with pytest.raises(BtmgError, match="holds a NearestNeighbor, expected a PerF or Direct"):
        load_model(bare, expected=(PerF, Direct))
    assert read_header(bare)["methods"] is None


def test_save_refuses_what_it_could_not_load(small, tmp_path):
    class Custom(NearestNeighbor):  # a class outside the allow-list
        pass

    with pytest.raises(BtmgError, match=r"holds test_persistence\..*Custom, which a model file may not hold"):
        save_model(Custom().fit(small), tmp_path / "custom.model")
    with pytest.raises(BtmgError, match="expected a fitted btmg-oc model"):
        save_model(NearestNeighbor(), tmp_path / "unfitted.model")
    with pytest.raises(BtmgError, match="does not exist"):
        save_model(NearestNeighbor().fit(small), tmp_path / "no" / "m.model")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# ------------------------------------------------------------------------- hostile and old files


class _Hostile:
    """Unpickled, it runs `code` (a pickle's __reduce__ may name any callable)."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self):
        return (exec, (self.code,))


def _touch(marker: Path) -> str:
    return f"open({str(marker)!r}, 'w').close()"


def _v1_file(path: Path, marker: Path) -> Path:
    """An old-style (v1) model file: the magic line, then a pickle that creates `marker`."""
    path.write_bytes(persistence._MAGIC + pickle.dumps({"header": {}, "model": _Hostile(_touch(marker))}, protocol=5))
    return path


def _one_line_naming(out: subprocess.CompletedProcess, path: Path) -> str:
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr and out.stdout == ""
    assert out.stderr.count("\n") == 1 and str(path) in out.stderr, out.stderr
    return out.stderr


def test_an_old_v1_file_is_refused_unread(tmp_path):
    marker, control = tmp_path / "pwned", tmp_path / "control"
    path = _v1_file(tmp_path / "old.model", marker)
    expected = (
        f"model {str(path)!r}: an old btmg-oc model file (pickle, format v1), which this version does not load "
        "because unpickling can run code; fit it again with `btmg-oc fit`"
    )
    with pytest.raises(BtmgError) as info:
        load_model(path)
    assert str(info.value) == expected
    with pytest.raises(BtmgError, match="an old btmg-oc model file"):
        read_header(path)
    out = run_cli("query", str(path), "--variation", "a=0.5", "b=0.5")
    assert expected in _one_line_naming(out, path)
    assert not marker.exists()
    # the file is a real attack: unpickled (here, a twin that touches another file), it runs its code
    pickle.loads(_v1_file(tmp_path / "twin.model", control).read_bytes()[len(persistence._MAGIC) :])
    assert control.exists()


def _state(payload: bytes) -> dict:
    return json.loads(zipfile.ZipFile(io.BytesIO(payload)).read("state.json"))


def _with_state(payload: bytes, state: dict) -> bytes:
    """A copy of a payload with another state.json (the arrays kept)."""
    source = zipfile.ZipFile(io.BytesIO(payload))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive:
        for name in source.namelist():
            archive.writestr(name, json.dumps(state) if name == "state.json" else source.read(name))
    return out.getvalue()


def _with_task(payload: bytes, node: object) -> bytes:
    """A copy of a payload whose model's task_ is `node`: a model that would load and answer
    normally, had the node been built."""
    state = _state(payload)
    entries = state["state"]
    entries["values"][entries["keys"].index("task_")] = node
    return _with_state(payload, state)


def _object(name: str, state: object) -> dict:
    return {"kind": "object", "id": 10_000, "type": name, "state": state}


HOSTILE = {
    # classes whose rebuilding would run or reach code: refused by name, before anything is built
    "builtins.exec": lambda code: _object("builtins.exec", {"kind": "tuple", "items": [code]}),
    "os.system": lambda code: _object("os.system", code),
    "subprocess.Popen": lambda code: _object("subprocess.Popen", {"kind": "dict", "keys": ["args"], "values": [code]}),
    # a NumPy scalar of dtype object would be a pickle
    "a NumPy object scalar": lambda code: {"kind": "scalar", "dtype": "object", "value": code},
}


@pytest.mark.parametrize("name", HOSTILE)
def test_a_file_naming_an_untrusted_type_is_refused_before_loading(small, tmp_path, name):
    marker = tmp_path / "pwned"
    header, payload = _split(_nn_file(small, tmp_path / "nn.model"))
    path = _write(tmp_path / "hostile.model", header, _with_task(payload, HOSTILE[name](_touch(marker))))
    with pytest.raises(BtmgError, match=rf"hostile\.model'.*refers to .*{name}.*which a model file may not hold"):
        load_model(path)
    assert not marker.exists()


def test_a_hostile_file_exits_2_and_runs_nothing(small, tmp_path):
    marker = tmp_path / "pwned"
    header, payload = _split(save_model(fit_methods(small, ("nn",)), tmp_path / "nn.model"))
    hostile = _with_task(payload, HOSTILE["builtins.exec"](_touch(marker)))
    path = _write(tmp_path / "hostile.model", header, hostile)
    out = run_cli("query", str(path), "--method", "nn", "--variation", "a=0.5", "b=0.5")
    assert "refers to builtins.exec, which a model file may not hold" in _one_line_naming(out, path)
    assert not marker.exists()
    # an array that is a pickle (dtype object): refused by NumPy's allow_pickle=False
    source = zipfile.ZipFile(io.BytesIO(payload))
    pickled = io.BytesIO()
    np.save(pickled, np.array([_Hostile(_touch(marker))], dtype=object), allow_pickle=True)
    out_zip = io.BytesIO()
    with zipfile.ZipFile(out_zip, "w") as archive:
        for name in source.namelist():
            archive.writestr(name, pickled.getvalue() if name == "arrays/0.npy" else source.read(name))
    path = _write(tmp_path / "pickled.model", header, out_zip.getvalue())
    assert "corrupted" in _one_line_naming(
        run_cli("query", str(path), "--method", "nn", "--variation", "a=0.5", "b=0.5"), path
    )
    assert not marker.exists()


def test_deep_old_and_foreign_version_files_are_refused(small, tmp_path):
    header, payload = _split(_nn_file(small, tmp_path / "nn.model"))
    deep: object = "x"
    for _ in range(100):  # within JSON's own limits, past the model file's
        deep = {"kind": "list", "items": [deep]}
    path = _write(tmp_path / "deep.model", header, _with_task(payload, deep))
    with pytest.raises(BtmgError, match=r"deep\.model'.*corrupted .nested deeper than 64 levels"):
        load_model(path)
    deeper = "[" * 100_000 + "]" * 100_000  # past JSON's: RecursionError inside json
    path = _write(tmp_path / "deeper.model", header, _with_state(payload, {}).replace(b"{}", deeper.encode()))
    with pytest.raises(BtmgError, match=r"deeper\.model'.*corrupted"):
        load_model(path)
    v2 = _write(tmp_path / "v2.model", dict(header, format="btmg-oc model v2"), payload)
    with pytest.raises(BtmgError, match=r"format 'btmg-oc model v2', expected 'btmg-oc model v3'; fit it again"):
        load_model(v2)
    other = _write(
        tmp_path / "other.model", dict(header, versions=dict(header["versions"], **{"scikit-learn": "0.24.2"})), payload
    )
    with pytest.raises(BtmgError, match=r"other\.model'.*written with scikit-learn 0\.24\.2, this is .*; fit it again"):
        load_model(other)


# ------------------------------------------------------------------------- writes that cannot tear


def test_atomic_open_replaces_whole_or_not_at_all(tmp_path):
    path = tmp_path / "f.bin"
    atomic_write_bytes(path, b"old")
    path.chmod(0o640)
    with pytest.raises(RuntimeError), atomic_open(path, "wb") as f:
        f.write(b"half of the new")
        raise RuntimeError("the writer failed")
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["f.bin"]
    with atomic_open(path, "w") as f:
        f.write("new é")
    assert path.read_text(encoding="utf-8") == "new é" and os.listdir(tmp_path) == ["f.bin"]
    assert path.stat().st_mode & 0o777 == 0o640  # the replaced file's permissions kept
    with pytest.raises(BtmgError, match="mode: expected one of w, wb"):
        atomic_open(path, "a").__enter__()
    with pytest.raises(BtmgError, match="does not exist"):
        atomic_write_bytes(tmp_path / "no" / "f.bin", b"")
    with pytest.raises(BtmgError, match="expected a file path, got the folder"):
        atomic_write_bytes(tmp_path, b"")


_FILE_SIZE_LIMIT = """
import os, resource, signal, sys
sys.path.insert(0, "tests")
from synthetic import synthetic_dataset
from btmg_oc import BtmgError
from btmg_oc.files import atomic_write_bytes
from btmg_oc.perf import NearestNeighbor, save_model

path = sys.argv[1]
bigger = NearestNeighbor().fit(synthetic_dataset(n_variations=200, n_random=1, n_local=1))
limit = os.path.getsize(path)
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # past the limit a write then fails with EFBIG, not a kill
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
for write in (lambda: save_model(bigger, path), lambda: atomic_write_bytes(path, b"x" * (limit + 1))):
    try:
        write()
        print("written")
    except BtmgError as exc:
        print("refused:", exc)
"""


def test_a_write_past_the_file_size_limit_leaves_the_old_model(small, tmp_path):
    path = _nn_file(small, tmp_path / "m.model")
    before = path.read_bytes()
    out = subprocess.run(
        [sys.executable, "-c", _FILE_SIZE_LIMIT, str(path)], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 2 and all(
        line.startswith(f"refused: path {str(path)!r}: could not write it") for line in lines
    )
    assert all("File too large" in line and "is unchanged" in line for line in lines), lines
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["m.model"]
    assert isinstance(load_model(path), NearestNeighbor)


# ------------------------------------------------------------------------- fit X --out X


def test_fit_refuses_to_write_the_model_over_its_campaign(tmp_path, capsys, monkeypatch):
    campaign = tmp_path / "c.journal"
    campaign.write_bytes(b"the campaign")
    os.link(campaign, tmp_path / "alias.journal")
    monkeypatch.chdir(tmp_path)
    for storage, out in (
        (str(campaign), str(campaign)),
        ("c.journal", str(tmp_path / "alias.journal")),
        ("sqlite:///c.journal", "./c.journal"),
    ):
        assert main(["fit", storage, "--out", out]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--out: expected a file other than the campaign STORAGE" in err
        assert f"--out {out!r} is the same file as STORAGE {storage!r}" in err
    assert campaign.read_bytes() == b"the campaign"


def test_values_keep_their_types(tmp_path):
    """NumPy scalars stay NumPy scalars of their dtype (np.float64 is also a Python float),
    containers keep their kind, and shared objects stay shared."""
    small = synthetic_dataset(n_variations=3, n_random=5, n_local=5)
    model = NearestNeighbor().fit(small)
    shared = np.arange(3.0)
    model.extra_ = {
        "f64": np.float64(0.1),
        "i64": np.int64(-3),
        "flag": np.bool_(True),
        "plain": 0.1,
        "nan": float("nan"),
        (1, "a"): [(), [1, 2.5]],
        "same": [shared, shared],
    }
    loaded = load_model(save_model(model, tmp_path / "m.model"))
    extra = loaded.extra_
    assert type(extra["f64"]) is np.float64 and type(extra["i64"]) is np.int64 and type(extra["flag"]) is np.bool_
    assert type(extra["plain"]) is float and np.isnan(extra["nan"])
    assert extra[(1, "a")] == [(), [1, 2.5]] and type(extra[(1, "a")][0]) is tuple
    assert extra["same"][0] is extra["same"][1] and np.array_equal(extra["same"][0], shared)


def test_a_model_that_would_unpack_past_the_limit_is_refused(small, tmp_path, monkeypatch):
    path = _nn_file(small, tmp_path / "nn.model")
    monkeypatch.setattr(persistence, "MAX_MODEL_UNPACKED_BYTES", 1000)
    with pytest.raises(BtmgError, match=r"nn\.model'.*unpacks to \d+ bytes, more than MAX_MODEL_UNPACKED_BYTES"):
        load_model(path)


def test_the_gp_factor_is_stored_as_its_lower_triangle_and_comes_back_bit_for_bit(fitted, saved, tmp_path):
    """A square array whose strict upper triangle is +0.0 (the reward GP's Cholesky factor
    `L_`) is stored packed, in half the bytes, and rebuilt in its own memory order; the round
    trip test above checks that every prediction, σ̂ included, is unchanged."""
    header, payload = _split(saved)
    state = _state(payload)
    packed = []

    def walk(node):
        if isinstance(node, dict):
            if node.get("kind") == "array" and "lower" in node:
                packed.append(node)
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(state)
    gp = fitted.get("perf").reward_model_.gp_
    n = gp.L_.shape[0]
    assert n >= 64 and any(node["lower"]["n"] == n for node in packed)
    loaded = load_methods(saved, task="synthetic").get("perf").surrogate_.reward
    assert loaded.L.tobytes() == gp.L_.tobytes() and np.isfortran(loaded.L) == np.isfortran(gp.L_)
    # A packed node whose size does not match its n is refused as a corrupted file, by name.
    node = next(p for p in packed if p["lower"]["n"] == n)
    node["lower"]["n"] = n + 1
    broken = _write(tmp_path / "broken.model", header, _with_state(payload, state))
    with pytest.raises(BtmgError, match="packed triangle"):
        load_methods(broken, task="synthetic")


def test_a_packed_triangle_counts_at_its_full_size_against_the_unpack_limit(saved, monkeypatch):
    """The limit on what a model may unpack to holds for the rebuilt square, not the packed
    half in the file: a file whose members fit is still refused if its triangles would not."""
    _, payload = _split(saved)
    members = sum(info.file_size for info in zipfile.ZipFile(io.BytesIO(payload)).infolist())
    monkeypatch.setattr(persistence, "MAX_MODEL_UNPACKED_BYTES", members + 1000)
    with pytest.raises(BtmgError, match="once its packed triangles are rebuilt"):
        load_methods(saved, task="synthetic")
    monkeypatch.setattr(persistence, "MAX_MODEL_UNPACKED_BYTES", 4 * members)
    assert load_methods(saved, task="synthetic").get("perf") is not None


# ------------------------------------------------------------------------- one method of a set


def test_a_set_loads_only_the_methods_asked_for(small, fitted, saved):
    """`load_methods(methods=...)` builds only those; one that shares another's fitted models
    (perf-smooth takes perf's) still gets them, and answers as from the whole set."""
    whole = load_methods(saved, task="synthetic")
    (name,) = load_methods(saved, task="synthetic", methods=["perf-smooth"]).models
    assert name == "perf-smooth"
    one = load_methods(saved, task="synthetic", methods=["perf-smooth"]).get("perf-smooth")
    v = VARIATIONS[0]
    np.testing.assert_array_equal(one.query(v).theta, whole.get("perf-smooth").query(v).theta)
    two = load_methods(saved, task="synthetic", methods=["direct", "perf"])
    assert list(two.models) == ["perf", "direct"]  # in the file's order
    np.testing.assert_array_equal(two.get("direct").query(v).theta, fitted.get("direct").query(v).theta)
    with pytest.raises(BtmgError, match="expected one of the fitted methods .*got 'magic'"):
        load_methods(saved, task="synthetic", methods=["magic"])
    with pytest.raises(BtmgError, match="holds no set of fitted methods"):
        load_model(_nn_file(small, saved.with_name("nn.model")), methods=["nn"])


def test_a_query_of_perf_from_a_file_loads_neither_scikit_learn_casadi_nor_the_tasks(saved):
    """What makes `btmg-oc query` start in about a second: PerF's fitted state is arrays, and a
    set's other methods (Direct holds a scikit-learn GP) are not built."""
    heavy = ("sklearn", "scipy.stats", "casadi", "pandas", "optuna", "pydrake", "pinocchio", "btmg_oc.tasks.base")
    code = (
        "import sys\n"
        "from btmg_oc.perf.persistence import load_methods\n"
        f"m = load_methods({str(saved)!r}, methods=['perf']).get('perf')\n"
        "q = m.query([0.3, 0.7])\n"
        "assert q.predicted_feasible is not None\n"
        f"print(' '.join(n for n in {heavy!r} if n in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO, check=True
    )
    assert out.stdout.strip() == ""

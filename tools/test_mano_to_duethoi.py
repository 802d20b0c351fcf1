"""Tests of tools/mano_to_duethoi.py on synthetic MANO pickles with the structure of the real ones:
a dict of numpy arrays, chumpy `Ch` objects and a scipy.sparse CSC joint regressor, pickled with
protocol 2. Fake `chumpy.ch` and `scipy.sparse.csc` modules stand in while pickling, so neither
package is needed. Also checks that the committed fixture `tests/fixtures/mano_synthetic_right.safetensors`
(which `tests/hand.rs` loads) is what the converter produces today; regenerate it with
`python tools/test_mano_to_duethoi.py --write-fixture`.

Run: `python -m pytest tools/`
"""

import contextlib
import json
import os
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mano_to_duethoi as m2d  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "mano_synthetic_right.safetensors"
FIXTURE_TIPS = [1, 2, 3, 0, 1]


class FakeCh:
    """Pickles like chumpy's `Ch` (its `__getstate__` drops only weak references)."""

    def __init__(self, x):
        self.x = np.asarray(x, dtype=np.float64)
        self._dirty_vars = set()
        self._itr = None
        self._depends_on_deps = {}
        self._make_dense = False
        self._make_sparse = False

    def __getstate__(self):
        return dict(self.__dict__)


class FakeCsc:
    """Pickles like an old scipy `csc_matrix`: its `__dict__` with `_shape`, data, indices, indptr."""

    def __init__(self, dense):
        dense = np.asarray(dense, dtype=np.float64)
        data, indices, indptr = [], [], [0]
        for col in range(dense.shape[1]):
            rows = np.nonzero(dense[:, col])[0]
            data.extend(dense[rows, col])
            indices.extend(rows)
            indptr.append(len(indices))
        self._shape = dense.shape
        self.maxprint = 50
        self.data = np.asarray(data)
        self.indices = np.asarray(indices, dtype=np.int32)
        self.indptr = np.asarray(indptr, dtype=np.int32)


class FakeChumpyAdd(FakeCh):
    """A chumpy expression node, which the converter cannot evaluate."""


@contextlib.contextmanager
def fake_mano_modules():
    """Registers `chumpy.ch.Ch`, `chumpy.ch_ops.add` and `scipy.sparse.csc.csc_matrix` as the
    fakes above while the block runs, so pickles name those classes as MANO's files do."""
    classes = {"chumpy.ch": ("Ch", FakeCh), "chumpy.ch_ops": ("add", FakeChumpyAdd), "scipy.sparse.csc": ("csc_matrix", FakeCsc)}
    names = ["chumpy", "scipy", "scipy.sparse", *classes]
    saved = {name: sys.modules.get(name) for name in names}
    saved_attrs = {cls: (cls.__module__, cls.__qualname__) for _, cls in classes.values()}
    try:
        for name in names:
            sys.modules[name] = types.ModuleType(name)
        for module, (attr, cls) in classes.items():
            setattr(sys.modules[module], attr, cls)
            cls.__module__, cls.__qualname__ = module, attr
        yield
    finally:
        for cls, (module, qualname) in saved_attrs.items():
            cls.__module__, cls.__qualname__ = module, qualname
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


def write_pickle(model, path):
    with fake_mano_modules(), open(path, "wb") as f:
        pickle.dump(model, f, protocol=2)


def kintree():
    parents = np.array(m2d.MANO_PARENTS, dtype=np.int64)
    parents[0] = 2**32 - 1
    return np.stack([parents, np.arange(16)])


def weights_for(v, rng):
    w = rng.random((v, 16)) ** 4
    return w / w.sum(axis=1, keepdims=True)


def synthetic_mano(v=778, seed=0, pca=True):
    """A MANO-shaped model with random values, its arrays wrapped as in MANO_RIGHT.pkl."""
    rng = np.random.default_rng(seed)
    j_regressor = np.zeros((16, v))
    for j in range(16):
        picks = rng.choice(v, 5, replace=False)
        j_regressor[j, picks] = rng.random(5)
        j_regressor[j] /= j_regressor[j].sum()
    model = {
        "v_template": rng.normal(0, 0.05, (v, 3)),
        "shapedirs": FakeCh(rng.normal(0, 1e-3, (v, 3, 10))),
        "posedirs": rng.normal(0, 1e-3, (v, 3, 135)),
        "J_regressor": FakeCsc(j_regressor),
        "weights": FakeCh(weights_for(v, rng)),
        "f": rng.integers(0, v, (2 * v - 4, 3)).astype(np.uint32),
        "kintree_table": kintree(),
        "J": rng.normal(0, 0.05, (16, 3)),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
        "hands_coeffs": rng.normal(0, 1, (7, 45)),
    }
    if pca:
        model["hands_components"] = rng.normal(0, 0.3, (45, 45))
        model["hands_mean"] = rng.normal(0, 0.1, 45)
    return model


def fixture_model():
    """The tiny model behind the committed fixture: a tetrahedron with values from closed formulas,
    which tests/hand.rs recomputes (in f64, then rounded to f32) to check the fixture."""
    v = 4
    v_template = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]]) + [0.01, -0.005, 0.003]
    k = np.arange(10)
    shapedirs = np.zeros((v, 3, 10))
    posedirs = np.zeros((v, 3, 135))
    for vi in range(v):
        for c in range(3):
            shapedirs[vi, c] = 1e-3 * (vi + 1) * (k + 1) * (1.0 if c == 1 else -0.5)
            posedirs[vi, c] = 1e-4 * (((vi * 3 + c) * 135 + np.arange(135)) % 13 - 6)
    j_regressor = np.zeros((16, v))
    weights = np.zeros((v, 16))
    for j in range(16):
        j_regressor[j, j % v] = 0.75
        j_regressor[j, (j + 1) % v] += 0.25
    for vi in range(v):
        weights[vi, vi] = 0.5
        weights[vi, vi + 6] = 0.3
        weights[vi, 15] = 0.2
    return {
        "v_template": v_template,
        "shapedirs": FakeCh(shapedirs),
        "posedirs": posedirs,
        "J_regressor": FakeCsc(j_regressor),
        "weights": weights,
        "f": np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.uint32),
        "kintree_table": kintree(),
        "bs_style": "lbs",
    }


def fixture_bytes(tmp_dir):
    """The fixture as the converter's command line writes it from the tiny model."""
    source = Path(tmp_dir) / "MANO_SYNTHETIC_RIGHT.pkl"
    out = Path(tmp_dir) / "fixture.safetensors"
    write_pickle(fixture_model(), source)
    tips = ",".join(map(str, FIXTURE_TIPS))
    assert m2d.main([str(source), str(out), "--name", "synthetic-mano", "--tip-vertex-ids", tips]) == 0
    return out.read_bytes()


def read_safetensors(path):
    """Tensors (name -> array) and config of a safetensors file, parsed independently of the writer."""
    data = Path(path).read_bytes()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    config = json.loads(header.pop("__metadata__")["config"])
    dtypes = {"F32": "<f4", "I64": "<i8"}
    tensors = {}
    end = 0
    for name, info in sorted(header.items(), key=lambda kv: kv[1]["data_offsets"]):
        lo, hi = info["data_offsets"]
        assert lo == end, f"{name} does not start where the previous tensor ends"
        end = hi
        tensors[name] = np.frombuffer(body[lo:hi], dtype=dtypes[info["dtype"]]).reshape(info["shape"])
    assert end == len(body), "the data section has trailing or missing bytes"
    return tensors, config, n


def convert_file(model, tmp_path, name="MANO_RIGHT.pkl", extra=()):
    source = tmp_path / name
    out = tmp_path / "hand.safetensors"
    write_pickle(model, source)
    code = m2d.main([str(source), str(out), *extra])
    return code, out


def test_converts_a_synthetic_right_model(tmp_path, capsys):
    model = synthetic_mano()
    code, out = convert_file(model, tmp_path)
    assert code == 0, capsys.readouterr().err
    tensors, config, header_len = read_safetensors(out)
    assert header_len % 8 == 0
    assert config == {
        "format": "duethoi.hand/1",
        "side": "right",
        "name": "MANO_RIGHT",
        "source": config["source"],
        "translation": "wrist_joint",
    }
    assert "MANO_RIGHT.pkl" in config["source"] and "licence" in config["source"]
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    np.testing.assert_array_equal(tensors["v_template"], f32(model["v_template"]))
    np.testing.assert_array_equal(tensors["shapedirs"], f32(model["shapedirs"].x))
    np.testing.assert_array_equal(tensors["posedirs"], f32(model["posedirs"]))
    np.testing.assert_array_equal(tensors["weights"], f32(model["weights"].x))
    np.testing.assert_array_equal(tensors["hands_components"], f32(model["hands_components"]))
    np.testing.assert_array_equal(tensors["hands_mean"], f32(model["hands_mean"]))
    # The sparse regressor comes back dense, entry for entry.
    dense = np.zeros((16, 778))
    csc = model["J_regressor"]
    for col in range(778):
        lo, hi = csc.indptr[col], csc.indptr[col + 1]
        dense[csc.indices[lo:hi], col] = csc.data[lo:hi]
    assert np.count_nonzero(dense) == 80
    np.testing.assert_array_equal(tensors["J_regressor"], f32(dense))
    assert tensors["kintree_parents"].tolist() == m2d.MANO_PARENTS
    assert tensors["faces"].dtype == np.int64
    np.testing.assert_array_equal(tensors["faces"], model["f"].astype(np.int64))
    assert tensors["tip_vertex_ids"].tolist() == [320, 443, 671, 554, 744]
    assert set(tensors) == {
        "v_template", "shapedirs", "posedirs", "J_regressor", "weights",
        "kintree_parents", "faces", "tip_vertex_ids", "hands_components", "hands_mean",
    }  # fmt: skip


def test_pca_is_optional_and_extra_shape_directions_are_dropped(tmp_path):
    model = synthetic_mano(v=800, seed=1, pca=False)
    model["shapedirs"] = FakeCh(np.random.default_rng(2).normal(0, 1e-3, (800, 3, 16)))
    code, out = convert_file(model, tmp_path)
    assert code == 0
    tensors, _, _ = read_safetensors(out)
    assert "hands_components" not in tensors and "hands_mean" not in tensors
    np.testing.assert_array_equal(tensors["shapedirs"], np.float32(model["shapedirs"].x[:, :, :10]))


def test_a_left_model_keeps_its_side_and_can_fix_its_shapedirs(tmp_path, capsys):
    model = synthetic_mano(seed=3)
    code, out = convert_file(model, tmp_path, name="MANO_LEFT.pkl")
    assert code == 0
    assert "--fix-left-shapedirs" in capsys.readouterr().err
    tensors, config, _ = read_safetensors(out)
    assert config["side"] == "left"
    np.testing.assert_array_equal(tensors["shapedirs"], np.float32(model["shapedirs"].x))

    code, out = convert_file(model, tmp_path, name="MANO_LEFT.pkl", extra=["--fix-left-shapedirs"])
    assert code == 0
    fixed, _, _ = read_safetensors(out)
    want = np.float32(model["shapedirs"].x)
    want[:, 0, :] *= -1
    np.testing.assert_array_equal(fixed["shapedirs"], want)

    assert convert_file(model, tmp_path, name="MANO_RIGHT.pkl", extra=["--fix-left-shapedirs"])[0] == 2
    assert "left model only" in capsys.readouterr().err
    assert convert_file(model, tmp_path, name="hand.pkl")[0] == 2
    assert "pass --side" in capsys.readouterr().err
    assert convert_file(model, tmp_path, name="hand.pkl", extra=["--side", "left"])[0] == 0


class Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_foreign_globals_are_refused_and_never_run(tmp_path, capsys):
    marker = tmp_path / "ran"
    model = synthetic_mano(v=800, seed=4)
    model["bs_style"] = Exploit(marker)
    code, _ = convert_file(model, tmp_path)
    assert code == 2
    assert "refusing to unpickle" in capsys.readouterr().err
    assert not marker.exists()

    model = synthetic_mano(v=800, seed=4)
    model["shapedirs"] = FakeChumpyAdd(np.zeros((800, 3, 10)))
    assert convert_file(model, tmp_path)[0] == 2
    assert "chumpy `chumpy.ch_ops.add`" in capsys.readouterr().err


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: m.pop("posedirs"), "has no `posedirs`"),
        (lambda m: m.__setitem__("posedirs", np.zeros((800, 3, 134))), "`posedirs` has shape (800, 3, 134)"),
        (lambda m: m["kintree_table"].__setitem__((0, 15), 13), "MANO's tree"),
        (lambda m: m["weights"].x.__setitem__((5, 0), 3.0), "vertex 5"),
        (lambda m: m["f"].__setitem__((2, 1), 800), "`f` must hold"),
        (lambda m: m["v_template"].__setitem__((0, 0), np.nan), "`v_template` has 1 NaN/Inf"),
        (lambda m: m.pop("hands_mean"), "not both"),
        (lambda m: m.__setitem__("shapedirs", FakeCh(np.zeros((800, 3, 8)))), "8 shape directions"),
    ],
)
def test_bad_models_are_refused_with_a_reason(tmp_path, capsys, edit, message):
    model = synthetic_mano(v=800, seed=5)
    edit(model)
    code, out = convert_file(model, tmp_path)
    assert code == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists(), "nothing is written on failure"


def test_bad_arguments_and_files_are_refused(tmp_path, capsys):
    model = synthetic_mano(seed=6)
    assert convert_file(model, tmp_path, extra=["--tip-vertex-ids", "1,2,3"])[0] == 2
    assert "5 vertex indices" in capsys.readouterr().err
    assert convert_file(model, tmp_path, extra=["--tip-vertex-ids", "1,2,x,4,5"])[0] == 2
    assert "comma-separated integers" in capsys.readouterr().err
    garbage = tmp_path / "MANO_RIGHT.pkl"
    garbage.write_bytes(b"not a pickle at all")
    assert m2d.main([str(garbage), str(tmp_path / "out.safetensors")]) == 2
    assert "not a readable MANO pickle" in capsys.readouterr().err
    assert m2d.main([str(tmp_path / "MANO_RIGHT_missing.pkl"), str(tmp_path / "o.safetensors")]) == 2
    assert "cannot read" in capsys.readouterr().err
    listed = tmp_path / "MANO_RIGHT.pkl"
    with open(listed, "wb") as f:
        pickle.dump([1, 2, 3], f, protocol=2)
    assert m2d.main([str(listed), str(tmp_path / "o.safetensors")]) == 2
    assert "not a MANO model dict" in capsys.readouterr().err


def test_the_committed_fixture_is_what_the_converter_writes(tmp_path):
    assert FIXTURE.exists(), f"{FIXTURE} is missing; run python tools/test_mano_to_duethoi.py --write-fixture"
    assert fixture_bytes(tmp_path) == FIXTURE.read_bytes(), "regenerate with --write-fixture and review the diff"
    tensors, config, _ = read_safetensors(FIXTURE)
    assert config["name"] == "synthetic-mano" and config["side"] == "right"
    assert tensors["tip_vertex_ids"].tolist() == FIXTURE_TIPS
    assert FIXTURE.stat().st_size < 16 * 1024


if __name__ == "__main__":
    if sys.argv[1:] != ["--write-fixture"]:
        sys.exit(f"usage: {sys.argv[0]} --write-fixture   (tests run under pytest)")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        FIXTURE.parent.mkdir(parents=True, exist_ok=True)
        FIXTURE.write_bytes(fixture_bytes(tmp))
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)")

"""Bad input raises the right exception with the CLI's message, and nothing from Python panics
across the boundary, crashes the interpreter or hangs it."""
import numpy as np
import pytest

import dha
from conftest import job

GEN = np.eye(10)[[1, 2, 3, 4, 0, 6, 7, 8, 9, 5]][None]  # C5 on two copies of the regular rep.
GOOD = np.random.default_rng(0).normal(size=(3, 30, 10))


def arrays(**change):
    kw = dict(train=GOOD, val=GOOD[:1], test=GOOD[:1], group="C5", generators=GEN, dt=0.1)
    kw.update(change)
    train, val, test = kw.pop("train"), kw.pop("val"), kw.pop("test")
    return dha.Dataset.from_arrays(train, val, test, **kw)


def nan_at(a, index):
    a = a.copy()
    a[index] = np.nan
    return a


CASES = [
    # (what, call, exception, words the message holds)
    ("unknown group", lambda: dha.Group("Q8x"), dha.ConfigError, ["Q8x"]),
    ("unknown robot", lambda: dha.Representation.robot("atlas"), dha.ConfigError, ["atlas", "mini_cheetah"]),
    ("not a representation", lambda: dha.Representation.from_generators("C5", 2 * np.eye(3)[None]), dha.ConfigError, []),
    ("matrices of rank 2", lambda: dha.Representation.from_generators("C5", np.eye(3)), dha.ConfigError, ["matrices", "[k, |X|, |X|]"]),
    ("integer arrays", lambda: arrays(train=np.ones((3, 30, 10), dtype=np.int64)), dha.ConfigError, ["train", "float32 or float64", "int64"]),
    ("a split of rank 2", lambda: arrays(val=GOOD[0]), dha.ConfigError, ["val", "(30, 10)"]),
    ("NaN in the training data", lambda: arrays(train=nan_at(GOOD, (1, 2, 3))), dha.DataError, ["train", "(1, 2, 3)", "NaN"]),
    ("infinity in the test data", lambda: arrays(test=GOOD[:1] * np.inf), dha.DataError, ["test", "inf"]),
    ("generators and elements", lambda: arrays(elements=GEN), dha.ConfigError, ["not both"]),
    ("no group action", lambda: arrays(generators=None), dha.ConfigError, ["generators", "elements"]),
    ("the wrong state dimension", lambda: arrays(generators=np.eye(4)[None]), dha.DataError, ["generators", "4 x 4", "10 x 10"]),
    ("a negative dt", lambda: arrays(dt=-1.0), dha.DataError, ["dt"]),
    ("an orbit that is not one", lambda: arrays(val_test_orbit="element_major"), dha.DataError, ["val", "|G| = 5"]),
    ("a bad orbit layout", lambda: arrays(val_test_orbit="sideways"), dha.ConfigError, ["val_test_orbit", "sideways"]),
    ("an observable out of range", lambda: arrays(observables=[("x", 4, 12)]), dha.DataError, ["observables", "4..12"]),
    ("a missing dataset", lambda: dha.Dataset.open("/no/such/dataset"), dha.NotFoundError, ["/no/such/dataset", "not found"]),
    ("a job that is not a dict", lambda: dha.train("job.json", progress=False), dha.ConfigError, ["job", "dict"]),
    ("an unknown job field", lambda: dha.train({**job("dae"), "modle": {}}, progress=False), dha.ConfigError, ["modle"]),
    ("a misspelled model field", lambda: dha.train({**job("dae"), "model": {"kind": "dae", "hiden": 3}}, progress=False), dha.ConfigError, ["model", "hiden"]),
    ("an impossible size", lambda: dha.train({**job("dae"), "model": {"layers": 1}}, progress=False), dha.ConfigError, ["model.layers"]),
    ("an unknown model kind", lambda: dha.train({**job("dae"), "model": {"kind": "transformer"}}, progress=False), dha.ConfigError, ["transformer"]),
    ("a state dimension no copy of the group fits", lambda: dha.train({**job("dae"), "system": {"kind": "linear", "group": "C5", "state_dim": 12}}, progress=False), dha.ConfigError, ["system.state_dim"]),
    ("zero threads", lambda: dha.train(job("dae"), threads=0, progress=False), dha.ConfigError, ["threads"]),
    ("a callback that is not one", lambda: dha.train(job("dae"), on_epoch=3, progress=False), dha.ConfigError, ["on_epoch"]),
    ("a diverging run", lambda: dha.train(job("dae", lr=1e30, epochs=30), progress=False), dha.TrainingError, ["diverged"]),
    ("a system beside a dataset", lambda: dha.train(job("dae"), dataset=arrays(), progress=False), dha.ConfigError, ["system", "dataset"]),
    ("a missing model file", lambda: dha.Model.load("/no/such/model.safetensors"), dha.NotFoundError, ["/no/such/model.safetensors"]),
    ("bytes that are no model", lambda: dha.Model.from_bytes(b"\x00" * 64), dha.ModelFileError, []),
    ("a missing results database", lambda: dha.results("/no/such/results.db"), dha.NotFoundError, ["/no/such/results.db"]),
    ("a bad status", lambda: dha.results("/no/such/results.db", status="finished"), dha.ConfigError, ["status", "finished"]),
    ("an unreachable coordinator", lambda: dha.status(connect="tcp/127.0.0.1:9", timeout=0.5), dha.ClusterError, ["127.0.0.1:9"]),
    ("a bad namespace", lambda: dha.status(namespace="a/b", timeout=0.5), dha.ConfigError, ["namespace", "a/b"]),
]


@pytest.mark.parametrize("what,call,exception,words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_raises_the_right_exception(what, call, exception, words):
    with pytest.raises(exception) as info:
        call()
    assert isinstance(info.value, dha.Error)
    for w in words:
        assert w in str(info.value), f"{what}: {w!r} not in {info.value}"


def test_errors_are_also_the_builtins_a_caller_expects():
    assert issubclass(dha.ConfigError, ValueError) and issubclass(dha.DataError, ValueError)
    assert issubclass(dha.NotFoundError, FileNotFoundError)
    assert issubclass(dha.ModelFileError, ValueError)
    assert issubclass(dha.ClusterError, ConnectionError)
    with pytest.raises(ValueError):
        dha.Group("nope")
    with pytest.raises(FileNotFoundError):
        dha.Model.load("/no/such/file")


def test_a_damaged_model_file_is_refused(tmp_path):
    model = dha.train(job("dae"), progress=False).model
    data = bytearray(model.to_bytes())
    for where in [len(data) // 2, len(data) - 3, 100]:
        damaged = bytearray(data)
        damaged[where] ^= 0x40
        (tmp_path / "m.safetensors").write_bytes(damaged)
        with pytest.raises(dha.ModelFileError):
            dha.Model.load(tmp_path / "m.safetensors")
    with pytest.raises(dha.ModelFileError):
        dha.Model.from_bytes(bytes(data[: len(data) // 3]))


def test_predict_checks_its_states():
    model = dha.train(job("dae"), progress=False).model
    with pytest.raises(dha.ConfigError, match="x0"):
        model.predict(np.zeros((3, 11)), 5)
    with pytest.raises(dha.ConfigError, match="x0"):
        model.predict(np.zeros((3, 10), dtype=np.int32), 5)
    with pytest.raises(dha.DataError, match="x0"):
        model.predict(np.full((3, 10), np.nan), 5)
    with pytest.raises(dha.ConfigError, match="too large"):
        model.predict(np.zeros((1000, 10)), 10**9)
    assert model.predict(np.zeros(10), 2).shape == (1, 3, 10)
    assert model.predict([[0.0] * 10], 2).shape == (1, 3, 10)


def test_junk_never_panics():
    # Whatever a caller passes, the answer is an exception Python knows, never a Rust panic.
    junk = [None, 0, -1, 2**70, 1.5, float("nan"), "", "x" * 1000, b"\xff", [], [[]], {}, {"a": 1},
            np.zeros(0), np.zeros((0, 0, 0)), np.zeros((2, 2, 2)), np.ones((1, 2, 3, 4)), object()]
    calls = [
        lambda x: dha.Group(x),
        lambda x: dha.Representation.from_generators("C5", x),
        lambda x: dha.Representation.from_elements(x, np.eye(2)[None]),
        lambda x: dha.Representation.generated_by(x),
        lambda x: dha.Dataset.from_arrays(x, x, x, group="C5", generators=GEN, dt=0.1),
        lambda x: dha.Dataset.from_arrays(GOOD, GOOD[:1], GOOD[:1], group=x, generators=GEN, dt=0.1),
        lambda x: dha.Dataset.from_arrays(GOOD, GOOD[:1], GOOD[:1], group="C5", generators=x, dt=0.1),
        lambda x: dha.Dataset.from_arrays(GOOD, GOOD[:1], GOOD[:1], group="C5", generators=GEN, dt=x),
        lambda x: dha.Dataset.system(x),
        lambda x: dha.Model.from_bytes(x),
        lambda x: dha.train(x, progress=False),
        lambda x: dha.train({"system": x}, progress=False),
        lambda x: dha.results(x),
    ]
    for call in calls:
        for x in junk:
            try:
                call(x)
            except (dha.Error, TypeError, ValueError, OverflowError):
                pass
            except BaseException as e:  # a PanicException derives from BaseException
                pytest.fail(f"{type(e).__name__} on {x!r}: {e}")

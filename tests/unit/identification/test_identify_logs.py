"""Identification's logs and differentiator: bad logs as one-line errors naming file, row and column;
segments at gaps and the training/validation split; the local-polynomial differentiator against
closed-form derivatives on an irregular grid."""
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from paths import ROOT

from diffforce import _io
from diffforce.errors import InputError
from diffforce.identification import inertia, logs, smoothing


def _log(k=200, n=3, dt=1e-3):
    t = np.arange(k) * dt
    cols = {"t": t}
    for kind in ("q", "dq", "tau"):
        cols.update({f"{kind}{i}": np.sin(t * i) for i in range(1, n + 1)})
    return cols


def _write(tmp_path, cols, name="log.csv"):
    path = tmp_path / name
    _io.write_csv(path, cols)
    return path


def _error(path, n=3, columns=None) -> str:
    with pytest.raises(InputError) as err:
        logs.read(path, n, columns)
    message = str(err.value)
    assert "\n" not in message and str(path) in message
    return message


def test_missing_column_names_file_and_column(tmp_path):
    cols = _log()
    del cols["tau2"]
    assert "no column 'tau2'" in _error(_write(tmp_path, cols))


def test_non_monotonic_time_names_row(tmp_path):
    cols = _log()
    cols["t"][50] = cols["t"][48]
    message = _error(_write(tmp_path, cols))
    assert "row 51" in message and "column 't'" in message and "increase" in message


def test_nan_row_names_row_and_column(tmp_path):
    cols = _log()
    cols["dq3"][120] = np.nan
    message = _error(_write(tmp_path, cols))
    assert "row 121" in message and "column 'dq3'" in message


def test_wrong_joint_count(tmp_path):
    message = _error(_write(tmp_path, _log(n=4)))
    assert "q1..q4" in message and "3 joints" in message


def test_text_in_a_numeric_column_names_row(tmp_path):
    path = tmp_path / "log.csv"
    text = _io.csv_bytes(_log()).decode().splitlines()
    row = text[7].split(",")
    row[4] = "oops"
    text[7] = ",".join(row)
    path.write_text("\n".join(text) + "\n")
    message = _error(path)
    assert "row 7" in message and "'oops'" in message


def test_column_mapping_and_parquet(tmp_path):
    cols = {("time" if k == "t" else k): v for k, v in _log().items()}
    path = tmp_path / "log.parquet"
    pq.write_table(pa.table(cols), path)
    log = logs.read(path, 3, {"t": "time"})
    np.testing.assert_array_equal(log["q"][:, 1], cols["q2"])
    assert "no column 't'" in _error(path)


def test_gaps_and_split_make_segments(tmp_path):
    cols = _log(k=1000)
    cols["t"][600:] += 0.5  # a gap of 0.5 s
    path = _write(tmp_path, cols)
    segs = logs.segments(path, logs.read(path, 3))
    assert [len(s.t) for s in segs] == [600, 400] and segs[1].first_row == 601
    train, valid = logs.split([path], 3, validation_fraction=0.3)
    assert all(s.t[-1] < v.t[0] for s in train for v in valid)
    assert sum(len(s.t) for s in train + valid) == 1000


def test_differentiator_on_an_irregular_grid():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 2000))
    w = smoothing.half_width(t, 0.04)
    # a quadratic is reproduced exactly (degree 2), wherever the samples fall
    x = 3.0 - 2.0 * t + 0.7 * t ** 2
    value, slope = smoothing.local_polynomial(t, x, w, 2, 1)
    inner = t[w:len(t) - w]
    np.testing.assert_allclose(value, x[w:len(t) - w], atol=1e-12)
    np.testing.assert_allclose(slope, -2.0 + 1.4 * inner, atol=1e-9)
    # a noisy sine: no delay (zero phase) and the noise averaged down
    x = np.sin(3 * t) + rng.normal(0, 1e-3, len(t))
    _, slope = smoothing.local_polynomial(t, x, w, 2, 1)
    err = slope - 3 * np.cos(3 * inner)
    assert np.sqrt(np.mean(err ** 2)) < 0.02
    lag = np.polyfit(-9 * np.sin(3 * inner), err, 1)[0]  # a delay d would show as err ≈ d·ẍ
    assert abs(lag) < 2e-4


def test_log_cholesky_round_trip_and_consistency():
    rng = np.random.default_rng(1)
    for _ in range(20):
        theta = rng.normal(size=10)
        m, c, I = (np.asarray(x) for x in inertia.to_body(theta))
        moments = np.linalg.eigvalsh(I)
        assert m > 0 and moments.min() > 0
        assert all(moments[k] <= moments[(k + 1) % 3] + moments[(k + 2) % 3] for k in range(3))
        np.testing.assert_allclose(inertia.from_body(m, c, I, floor=0.0), theta, rtol=1e-7, atol=1e-9)


def test_the_example_config_is_valid():
    from diffforce.identification.command import Config
    from diffforce.studies.config import reader
    from diffforce.studies.config.schema import decode
    cfg = decode(reader.load(ROOT / "identify" / "panda.toml"), Config)
    assert cfg.armature == 0.0 and cfg.end_link == "panda_hand"

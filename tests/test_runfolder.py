"""A run folder's data files written fast and read back the same (etswarm.outputs.runfolder): ``events.csv``
against a plain CSV writer, ``timeseries.npz`` against what was given."""

import csv
import io
import zipfile

import numpy as np
import pytest

from etswarm.engine import batch
from etswarm.outputs import runfolder

from conftest import short_thesis


def _plain_events(res) -> str:
    """events.csv as the csv module writes it from the records, row by row (what write_events must equal)."""
    f = io.StringIO()
    w = csv.writer(f, lineterminator="\n")
    w.writerow(("step", "t", "robot", "delta_norm", "threshold"))
    n = res.steps_done
    for k in range(n):
        for i in range(res.fired.shape[1]):
            if res.fired[k, i]:
                w.writerow((k, repr(float(res.t[k])), i + 1, repr(float(res.delta_norm[k, i])),
                            repr(float(res.threshold[k, i]))))
    return f.getvalue()


@pytest.mark.parametrize("trigger", ["estimation_error", "lyapunov"])  # (one threshold a step, and one a robot)
def test_events_equal_a_plain_csv_writer_across_chunks(tmp_path, monkeypatch, trigger):
    res = batch.simulate(short_thesis(1.0, trigger=trigger))
    assert res.fired.sum() > 50
    monkeypatch.setattr(runfolder, "EVENTS_CHUNK", 7)  # (many chunks, none aligned with a step)
    runfolder.write_events(tmp_path / "events.csv", res)
    assert (tmp_path / "events.csv").read_text() == _plain_events(res)


def test_timeseries_read_back_bit_for_bit_and_noise_is_stored_not_compressed(tmp_path):
    rng = np.random.default_rng(3)
    arrays = {
        "noise": rng.normal(size=(400, 500)),  # 1.6 MB of floats: zlib gains nothing
        "flags": np.zeros((1200, 1000), dtype=bool),  # 1.2 MB of zeros
        "stamps": np.repeat(np.arange(300, dtype=np.int64), 800).reshape(300, 800),
        "small": rng.normal(size=(5, 3)),
        "scalar": np.array(2.5),
        "empty": np.zeros((0, 4)),
        "strided": rng.normal(size=(600, 600))[::2, ::3],  # (not contiguous)
    }
    path = tmp_path / "ts.npz"
    runfolder.write_npz(path, arrays)
    with np.load(path) as z:
        assert set(z.files) == set(arrays)
        for name, a in arrays.items():
            assert z[name].dtype == a.dtype and z[name].shape == a.shape, name
            assert np.array_equal(z[name], a), name
    with zipfile.ZipFile(path) as zf:
        how = {i.filename: i.compress_type for i in zf.infolist()}
    assert how["noise.npy"] == zipfile.ZIP_STORED
    assert how["flags.npy"] == how["stamps.npy"] == how["small.npy"] == zipfile.ZIP_DEFLATED
    # the zeros and the stamps (3.1 MB) took almost nothing; the noise is all there
    assert path.stat().st_size < arrays["noise"].nbytes + arrays["strided"].nbytes + 50_000

"""Long runs that lose nothing: file modes, outputs refused before a run, progress lines,
signals, checkpoints."""

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac import io

from conftest import BACKENDS_XLA_SLOW, disorder, jaxfrac_cli

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o077, 0o600)])
def test_results_file_mode_follows_the_umask(small, tmp_path, umask, mode):
    res = jf.simulate(disorder(small, 0.3), small, vs=1e-2)
    old = os.umask(umask)
    try:
        path = io.write_results(tmp_path / "a.h5", res, small)
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == mode
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]
    from jaxfrac.run.ensemble import EnsembleInterrupted

    old = os.umask(umask)
    try:  # a checkpoint too
        with pytest.raises(EnsembleInterrupted):
            jf.run_ensemble(disorder(small, 0.3)[None], small, vs=1e-2, checkpoint=tmp_path / "c.ckpt",
                            stop=lambda: True)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "c.ckpt").stat().st_mode) == mode


def test_unwritable_output_is_refused_before_the_run(tmp_path):
    (tmp_path / "dir.h5").mkdir()
    (tmp_path / "file").write_text("")
    cases = [(tmp_path / "dir.h5", "is a directory"), (tmp_path / "file" / "x.h5", "not a directory")]
    (tmp_path / "fig.png").mkdir()
    cases.append((tmp_path / "fig.h5", "is a directory"))  # the figure's path
    if os.geteuid() != 0:  # root writes anywhere
        (tmp_path / "ro").mkdir(mode=0o555)
        cases.append((tmp_path / "ro" / "x.h5", "no write permission"))
    for out, word in cases:
        t = time.perf_counter()
        p = jaxfrac_cli("run", "--cols", "8", "--rows", "6", "--samples", "1", "--out", out)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 1 and len(lines) == 1 and word in lines[0], p.stderr
        assert "samples on a" not in p.stdout  # refused before the run started
        assert time.perf_counter() - t < 30
    assert not (tmp_path / "fig.h5").exists()


def test_stability_bound_is_refused_before_the_run(tmp_path):
    p = jaxfrac_cli("run", "--solver", "rk4", "--dt", "0.1", "--out", tmp_path / "x.h5")
    assert p.returncode == 1 and "stability bound" in p.stderr and "samples on a" not in p.stdout


def test_progress_off_a_terminal_is_plain_lines_with_a_time_left(small):
    import io as _io

    from jaxfrac.run.ensemble import Progress

    ks = np.stack([disorder(small, 0.2, seed=s) for s in range(3)])
    buf = _io.StringIO()
    jf.run_ensemble(ks, small, vs=1e-2, lanes=2, chunk_seconds=0.01, progress=Progress(3, stream=buf, every=0.0))
    text = buf.getvalue()
    lines = text.splitlines()
    assert "\r" not in text and text.endswith("\n") and len(lines) > 3
    assert lines[-1].startswith("  samples 3/3 | running 0 | ") and "strain" not in lines[-1]
    before = [ln for ln in lines if ln.startswith("  samples 0/3")]
    assert before and all("? left" not in ln for ln in before)  # estimated before any sample ends
    buf = _io.StringIO()  # every 30 s: a short run prints its last line only
    jf.run_ensemble(ks[:1], small, vs=1e-2, progress=Progress(1, stream=buf))
    assert buf.getvalue().count("\n") == 1 and "samples 1/1" in buf.getvalue()


def test_work_fraction_from_the_strain_reached():
    from jaxfrac.run.ensemble import END_OVER_PEAK, TAIL_DONE, work_fraction

    # nothing finished, nobody past the peak: bounded by max_strain
    f, bound = work_fraction(4, [], [0.1, 0.1], [0.1, 0.1], [1.0, 1.0], [1.0, 1.0], 2.0)
    assert bound and np.isclose(f, 0.2 / 2.0 / 4)
    # one lane past its peak (stress at half its maximum)
    f, bound = work_fraction(2, [], [0.1, 0.1], [0.08, 0.05], [0.5, 1.0], [1.0, 1.0], 2.0)
    assert not bound and np.isclose(f, 2 * 0.1 / (END_OVER_PEAK * 0.08) / 2)
    # finished samples fix the final strain: a running lane's is the mean of those that ended
    # beyond its strain (0.5 for a lane at 0.3 among ends 0.1 and 0.5; the mean of all, 0.3,
    # would call it done); past every finished one it counts TAIL_DONE, never 1
    f, bound = work_fraction(4, [0.1, 0.5], [0.3, 0.05], [0.1, 0.04], [0.5, 1.0], [1.0, 1.0], 2.0)
    assert not bound and np.isclose(f, (2 + 0.3 / 0.5 + 0.05 / 0.3) / 4)
    f, bound = work_fraction(3, [0.2, 0.2], [0.3], [0.1], [0.5], [1.0], 2.0)
    assert not bound and np.isclose(f, (2 + TAIL_DONE) / 3)


def _equal_results(a, b):
    import dataclasses

    for f in dataclasses.fields(a):
        x, y = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
        assert x.shape == y.shape and x.dtype == y.dtype, f.name
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_run_ensemble_resumes_from_its_checkpoint_to_the_bit(small, tmp_path, backend):
    """Stopped twice (mid-sample, with some samples finished and some queued), resumed from
    the checkpoint each time: the same Result, every field to the bit, as without a stop."""
    if backend == "ffi" and not jf.engine.kernel.available():
        pytest.skip("no C kernel")
    from jaxfrac.run.ensemble import EnsembleInterrupted

    ks = np.stack([disorder(small, 0.3, seed=s) for s in range(5)])
    kw = dict(vs=1e-2, lanes=2, backend=backend, chunk_seconds=0.005)
    ref = jf.run_ensemble(ks, small, **kw)
    ck = tmp_path / "run.ckpt"
    seen, polls = {}, []
    rules = [lambda: polls.append(1) or len(polls) == 3,  # early: every sample in flight or queued
             lambda: seen.get("done", 0) >= 2]  # later: two finished, others in flight
    done = []
    for rule in rules:
        with pytest.raises(EnsembleInterrupted) as e:
            jf.run_ensemble(ks, small, checkpoint=ck, stop=rule, progress=seen.update, **kw)
        assert e.value.checkpoint == ck and ck.exists()
        done.append(len(e.value.indices))
    assert done[0] == 0 and 2 <= done[1] < 5, done
    res = jf.run_ensemble(ks, small, checkpoint=ck, **kw)
    assert not ck.exists()  # removed once the run completed
    _equal_results(res, ref)


def test_a_mismatched_or_corrupt_checkpoint_is_refused_and_kept(small, tmp_path):
    from jaxfrac.run.ensemble import EnsembleInterrupted

    ks = np.stack([disorder(small, 0.3, seed=s) for s in range(3)])
    ck = tmp_path / "run.ckpt"
    with pytest.raises(EnsembleInterrupted):
        jf.run_ensemble(ks, small, vs=1e-2, lanes=2, checkpoint=ck, stop=lambda: True)
    before = ck.read_bytes()
    cases = [(dict(vs=1e-2, max_strain=1.0), "options"), (dict(vs=2e-2), "v_s"),
             (dict(vs=1e-2, k=ks * 1.5), "spring constants")]
    if jf.engine.kernel.available():
        cases.append((dict(vs=1e-2, backend="xla"), "backend"))
    for kw, word in cases:
        with pytest.raises(jf.InputError, match=word) as e:
            jf.run_ensemble(kw.pop("k", ks), small, checkpoint=ck, **{"lanes": 2, **kw})
        assert "remove it" in str(e.value)
        assert ck.read_bytes() == before  # never overwritten
    import h5py

    with h5py.File(ck, "r+") as f:
        f.attrs["jaxfrac_version"] = "0.0.1"
    with pytest.raises(jf.InputError, match="0.0.1"):
        jf.run_ensemble(ks, small, vs=1e-2, lanes=2, checkpoint=ck)
    ck.write_bytes(before[: len(before) // 2])
    with pytest.raises(jf.InputError, match="cannot be read"):
        jf.run_ensemble(ks, small, vs=1e-2, lanes=2, checkpoint=ck)
    assert ck.stat().st_size == len(before) // 2


# 16 samples through 8 lanes: the queued half cannot start before a chunk boundary, where the
# signal is seen, so a signalled run can never complete within the chunk it was signalled in.
RUN = ["run", "--cols", "11", "--rows", "10", "--samples", "16", "--lanes", "8", "--vs", "2e-3", "--no-plot",
       "--progress-every", "0.2", "--checkpoint-every", "0.5"]


def _datasets(path):
    import h5py

    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f.keys()}


def _start(out, *extra):
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "jaxfrac.cli", *RUN, "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _wait_for(p, n_done, timeout=120):
    """Read the run's progress lines on stderr until at least ``n_done`` samples are done."""
    import re

    t, seen = time.perf_counter(), []
    while time.perf_counter() - t < timeout:
        line = p.stderr.readline()
        if not line:
            break
        seen.append(line)
        m = re.search(r"samples (\d+)/", line)
        if m and int(m.group(1)) >= n_done:
            return "".join(seen)
    raise AssertionError(f"never saw {n_done} samples done:\n" + "".join(seen))


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref.h5"
    p = jaxfrac_cli(*RUN, "--out", out)  # in this process; the interrupted run below is a process of its own
    assert p.returncode == 0, p.stderr
    return _datasets(out)


@pytest.mark.parametrize("sig", [signal_name for signal_name in ("SIGTERM", "SIGINT")])
def test_cli_signal_checkpoints_and_the_rerun_equals_an_uninterrupted_run(tmp_path, reference_run, sig):
    import signal

    out = tmp_path / "run.h5"
    ckpt = Path(str(out) + ".ckpt")
    p = _start(out)
    _wait_for(p, 2)  # some finished, others in flight
    p.send_signal(getattr(signal, sig))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 128 + getattr(signal, sig), err
    assert sig in err and "finished samples written" in err and "rerun the same command" in err
    assert ckpt.exists() and out.exists()
    part = _datasets(out)
    assert 2 <= len(part["sigma_max"]) < 16
    if sig == "SIGTERM":  # another run's command is refused, the checkpoint kept as it is
        before = ckpt.read_bytes()
        other = jaxfrac_cli(*RUN, "--out", out, "--seed", "1")
        lines = [ln for ln in other.stderr.splitlines() if ln.strip()]
        assert other.returncode == 1 and len(lines) == 1 and "spring constants" in lines[0], other.stderr
        assert ckpt.read_bytes() == before
    q = jaxfrac_cli(*RUN, "--out", out)  # the same command resumes
    assert q.returncode == 0 and "resuming from the checkpoint" in q.stdout, q.stderr
    assert not ckpt.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]
    final = _datasets(out)
    assert final.keys() == reference_run.keys()
    for name, x in reference_run.items():  # every observable and every break, to the bit
        assert np.array_equal(final[name], x, equal_nan=x.dtype.kind == "f"), name


def test_cli_second_signal_exits_at_once_leaving_complete_files(tmp_path):
    """A second SIGTERM exits with 143 at once; the files left are whole (never a temporary
    or half-written one). Whether it lands during a write depends on timing."""
    import signal

    out = tmp_path / "run.h5"
    p = _start(out, "--checkpoint-every", "0.05")
    _wait_for(p, 1)
    p.send_signal(signal.SIGTERM)
    while "send it again" not in p.stderr.readline():
        pass
    p.send_signal(signal.SIGTERM)  # while it checkpoints and writes (or just after)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    names = sorted(f.name for f in tmp_path.iterdir())
    assert all(not n.startswith(".") for n in names), names  # no temporary file left
    for f in tmp_path.iterdir():  # whatever is there is complete
        import h5py

        with h5py.File(f, "r") as h:
            assert h.attrs["format"] in ("jaxfrac-results", "jaxfrac-checkpoint")


def test_an_experiment_point_resumes_mid_point(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT))
    from experiments import _common
    from jaxfrac.run.ensemble import EnsembleInterrupted

    p = _common.Point("sigma_r", 0.3, 10.0, _common.QUICK)
    ref = _common.run_point(p, tmp_path / "ref", progress=False)
    polls = []
    monkeypatch.setattr(_common, "STOP", lambda: polls.append(1) or len(polls) == 2)  # after 200 steps
    with pytest.raises(EnsembleInterrupted):
        _common.run_point(p, tmp_path / "run", progress=False)
    path = _common.point_path(tmp_path / "run", p)
    assert _common.checkpoint_path(path).exists() and not path.exists()
    monkeypatch.setattr(_common, "STOP", None)
    got = _common.run_point(p, tmp_path / "run", progress=False)
    assert not _common.checkpoint_path(path).exists()
    for name, x in ref.data.items():
        assert np.array_equal(got[name], x, equal_nan=x.dtype.kind == "f"), name

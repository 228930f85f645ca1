"""A fleet split over two processes (JAX's multi-controller runtime, a localhost coordinator) flies every vehicle
as one process does."""

import os
import socket
import subprocess
import sys

import numpy as np
import pytest

import quadjax as qj


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _simulate(extra, out, **popen):
    # 0.4 s is too short for the spread fleet to settle within simulate's default 5 cm: the test asks each run
    # to pass at 1 m (exit 0) and compares the trajectories themselves.
    argv = [sys.executable, "-m", "quadjax.cli", "simulate", "--num", "8", "--duration", "0.4", "--x64"]
    argv += ["--tolerance", "1.0"]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # one CPU device per process
    return subprocess.Popen(
        argv + extra + ["--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        **popen,
    )


def test_two_processes_fly_the_fleet_of_one(tmp_path):
    """`quadjax simulate --coordinator 127.0.0.1:PORT --num-processes 2 --process-id I`: each process flies its
    half of the same 8-vehicle fleet and writes it with the vehicles' indices; together they equal the
    one-process run (float64, within 1e-12 m), and process 0 prints the whole fleet's summary."""
    addr = f"127.0.0.1:{_free_port()}"
    procs = [
        _simulate(["--coordinator", addr, "--num-processes", "2", "--process-id", str(i)], tmp_path / "split.npz")
        for i in range(2)
    ]
    single = _simulate([], tmp_path / "one.npz")
    outs = []
    for p in [*procs, single]:
        try:
            out, _ = p.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            for q in [*procs, single]:
                q.kill()
            pytest.fail("a simulate process did not finish in 240 s")
        outs.append(out)
        assert p.returncode == 0, out
    assert "8 vehicles over 2 processes" in outs[0], outs[0]
    assert "process 0 of 2: vehicles 0..3" in outs[0] and "process 1 of 2: vehicles 4..7" in outs[1], outs
    one = np.load(tmp_path / "one.npz")
    parts = [np.load(tmp_path / f"split.p{i}of2.npz") for i in range(2)]
    index = np.concatenate([p["vehicle_index"] for p in parts])
    np.testing.assert_array_equal(np.sort(index), np.arange(8))
    for key in ("pos", "vel", "quat", "omega", "params_inertia", "params_thrust_coef"):
        split = np.concatenate([p[key] for p in parts])
        np.testing.assert_allclose(split, one[key][index], rtol=0, atol=1e-12, err_msg=key)


def test_initialize_asks_for_all_three_or_none():
    with pytest.raises(ValueError, match="together"):
        qj.distributed.initialize("127.0.0.1:1234")
    with pytest.raises(ValueError, match="expected 0 <= process_id < num_processes"):
        qj.distributed.initialize("127.0.0.1:1234", num_processes=2, process_id=2)

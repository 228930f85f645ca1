"""Flight-log readers: round trips, unit conversions, every bad-log case, random corruption."""

import math
import struct
import warnings
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadjax.sysid import logs as L


def _fast_stream(n=200, rate=500.0, t0=3.0, seed=0):
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) / rate
    values = {
        "acc.x": rng.normal(0, 0.1, n),
        "acc.y": rng.normal(0, 0.1, n),
        "acc.z": 1.0 + rng.normal(0, 0.1, n),
        "gyro.x": rng.normal(0, 30, n),
        "gyro.y": rng.normal(0, 30, n),
        "gyro.z": rng.normal(0, 30, n),
        **{f"motor.m{i}": rng.integers(20000, 60000, n).astype(float) for i in range(1, 5)},
    }
    codes = {k: ("H" if k.startswith("motor") else "f") for k in values}
    return t, values, codes


def _pose_stream(t_fast, every=5):
    t = t_fast[::every]
    ang = 0.3 * np.sin(t)
    values = {
        "locSrv.x": np.cos(t),
        "locSrv.y": np.sin(t),
        "locSrv.z": 1.0 + 0 * t,
        "locSrv.qw": np.cos(ang / 2),
        "locSrv.qx": 0 * t,
        "locSrv.qy": 0 * t,
        "locSrv.qz": np.sin(ang / 2),
    }
    return t, values, {k: "f" for k in values}


@pytest.fixture
def sdlog(tmp_path):
    t, v, c = _fast_stream()
    path = tmp_path / "flight.bin"
    L.write_sdlog(path, [("fixedFrequency", t, v, c)], version=2)
    return path, t, v


@pytest.mark.parametrize("version", [1, 2])
def test_sdlog_round_trip_converts_units_and_aligns_streams(tmp_path, version):
    t, v, c = _fast_stream()
    tp, vp, cp = _pose_stream(t)
    path = tmp_path / "two_streams.bin"
    L.write_sdlog(path, [("fixedFrequency", t, v, c), ("pose", tp, vp, cp)], version=version)
    before = path.read_bytes()
    log = L.read_sdlog(path)
    assert path.read_bytes() == before  # input never modified
    assert log.meta["version"] == version and log.meta["crc"] == "ok"
    assert log.meta["streams"] == {"fixedFrequency": 200, "pose": 40}
    # The command stream is the time base, trimmed to where the pose stream also has data.
    keep = (t >= tp[0]) & (t <= tp[-1])
    tol_t = 1e-3 if version == 1 else 1e-6  # v1 stores ms
    np.testing.assert_allclose(log.time, t[keep], atol=tol_t)
    np.testing.assert_array_equal(log.commands, np.stack([v[f"motor.m{i}"] for i in range(1, 5)], -1)[keep])
    np.testing.assert_allclose(log.gyro[:, 0], np.radians(v["gyro.x"][keep]), rtol=1e-6)
    np.testing.assert_allclose(log.accel[:, 2], L.STANDARD_GRAVITY * v["acc.z"][keep], rtol=1e-6)
    # Pose interpolated linearly between its 100 Hz samples (cos/sin: error below h²/8 · max|f''|).
    np.testing.assert_allclose(log.pos[:, 0], np.cos(log.time), atol=(0.01**2) / 8 + 1e-6 + tol_t)
    yaw = 2 * np.arctan2(log.quat[:, 3], log.quat[:, 0])
    np.testing.assert_allclose(yaw, 0.3 * np.sin(log.time), atol=1e-4 + tol_t)
    np.testing.assert_allclose(np.linalg.norm(log.quat, axis=1), 1.0, atol=1e-12)


def test_real_format_header_parses(shared_data):
    log = L.load_log(shared_data / "arpl-cf21-imu-pwm" / "log16")
    assert log.meta["crc"] == "ok" and log.meta["version"] == 2
    assert log.signals == ["gyro", "accel"] and log.num_rotors == 4
    assert log.num_samples == 47182
    assert 46.0 < log.duration < 47.0
    # On the ground before take-off: the accelerometer reads +1 g along body z, gyro ~0.
    ground = log.time < log.time[0] + 2.0
    assert np.mean(log.accel[ground, 2]) == pytest.approx(9.81, abs=0.1)
    assert np.abs(log.gyro[ground]).max() < 0.05


def test_truncated_final_record_warns_and_is_dropped(sdlog, tmp_path):
    path, t, _ = sdlog
    data = path.read_bytes()[:-4]  # no CRC: power cut ...
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[:-7])  # ... in the middle of the last record
    with pytest.warns(L.LogWarning, match=r"cut.bin: truncated final record \(\d+ byte\(s\)\) dropped"):
        log = L.read_sdlog(cut)
    assert log.num_samples == len(t) - 1
    assert log.meta["truncated_bytes"] > 0 and log.meta["crc"] == "missing"


def test_file_without_crc_at_record_boundary_warns(sdlog, tmp_path):
    path, t, _ = sdlog
    nocrc = tmp_path / "nocrc.bin"
    nocrc.write_bytes(path.read_bytes()[:-4])
    with pytest.warns(L.LogWarning, match="no CRC"):
        assert L.read_sdlog(nocrc).num_samples == len(t)


def _header_len(data: bytes) -> int:
    return data.index(b"motor.m4(H)\x00") + len("motor.m4(H)\x00")


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda d: b"\xbd" + d[1:], r"wrong magic byte 0xBD, expected 0xBC"),
        (lambda d: d[:1] + struct.pack("<H", 3) + d[3:], r"unknown format version 3, expected one of \(1, 2\)"),
        (lambda d: d[:-1] + bytes([d[-1] ^ 0xFF]), r"bad CRC32: stored 0x[0-9A-F]{8}, computed 0x[0-9A-F]{8}"),
        (lambda d: d[:30], r"header truncated"),
        (lambda d: b"", r"empty file"),
        (lambda d: d[: _header_len(d)], r"no records \(empty event streams\)"),
    ],
    ids=["magic", "version", "crc", "header", "empty", "no-records"],
)
def test_bad_sdlogs_raise_naming_the_file(sdlog, tmp_path, mutate, match):
    path, _, _ = sdlog
    bad = tmp_path / "bad.bin"
    bad.write_bytes(mutate(path.read_bytes()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", L.LogWarning)
        with pytest.raises(L.LogError, match=r"bad.bin: " + match):
            L.read_sdlog(bad)


def test_unknown_event_id_and_time_going_backwards(tmp_path):
    t, v, c = _fast_stream(n=20)
    path = tmp_path / "a.bin"
    L.write_sdlog(path, [("fixedFrequency", t, v, c)])
    data = bytearray(path.read_bytes()[:-4])
    h = _header_len(bytes(data))
    data[h : h + 2] = struct.pack("<H", 7)
    bad = tmp_path / "id.bin"
    bad.write_bytes(bytes(data) + struct.pack("<I", zlib.crc32(bytes(data))))
    with pytest.raises(L.LogError, match=r"id.bin: unknown event id 7 at byte \d+"):
        L.read_sdlog(bad)
    t2 = t.copy()
    t2[10] = t2[5]
    L.write_sdlog(tmp_path / "back.bin", [("fixedFrequency", t2, v, c)])
    with pytest.raises(L.LogError, match=r"back.bin: time not increasing in event stream 'fixedFrequency' at record 6"):
        L.read_sdlog(tmp_path / "back.bin")


def test_missing_commands_and_nan(tmp_path):
    t, v, c = _fast_stream(n=20)
    no_motor = {k: x for k, x in v.items() if not k.startswith("motor")}
    L.write_sdlog(tmp_path / "m.bin", [("imu", t, no_motor, c)])
    with pytest.raises(
        L.LogError, match=r"m.bin: missing required signals: rotor commands \(pwm.m1_pwm, .* or motor.m1"
    ):
        L.read_sdlog(tmp_path / "m.bin")
    v2 = dict(v)
    v2["gyro.y"] = v["gyro.y"].copy()
    v2["gyro.y"][4] = np.nan
    L.write_sdlog(tmp_path / "nan.bin", [("fixedFrequency", t, v2, c)])
    with pytest.raises(L.LogError, match=r"nan.bin: gyro contains NaN or inf \(1 value\(s\), first at sample 4\)"):
        L.read_sdlog(tmp_path / "nan.bin")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_corruption_raises_only_log_error(tmp_path_factory, data):
    """Flip, delete or truncate bytes anywhere: the reader returns a log or raises LogError, nothing else."""
    t, v, c = _fast_stream(n=30)
    tp, vp, cp = _pose_stream(t, every=3)
    path = tmp_path_factory.mktemp("fuzz") / "f.bin"
    L.write_sdlog(path, [("fixedFrequency", t, v, c), ("pose", tp, vp, cp)], version=data.draw(st.sampled_from([1, 2])))
    raw = bytearray(path.read_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "delete", "insert"]))
    pos = data.draw(st.integers(0, len(raw) - 1))
    if kind == "flip":
        raw[pos] ^= data.draw(st.integers(1, 255))
    elif kind == "truncate":
        raw = raw[:pos]
    elif kind == "delete":
        del raw[pos : pos + data.draw(st.integers(1, 16))]
    else:
        raw[pos:pos] = bytes(data.draw(st.lists(st.integers(0, 255), min_size=1, max_size=8)))
    path.write_bytes(bytes(raw))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", L.LogWarning)
        try:
            log = L.read_sdlog(path)
        except L.LogError as e:
            assert str(path) in str(e)
        else:
            assert np.all(np.diff(log.time) > 0) and np.all(np.isfinite(log.commands))


def test_csv_with_mapping_and_units(tmp_path):
    t = np.arange(50) * 0.002
    rows = ["stamp_ms,m1,m2,m3,m4,gx,gy,gz,ax,ay,az,qx,qy,qz,qw,extra"]
    for k, tk in enumerate(t):
        rows.append(
            f"{tk * 1e3},{30000 + k},{30001},{30002},{30003},{90.0},{0},{-180.0},0,0,1.0,0,0,0.0998334,0.9950042,x"
        )
    path = tmp_path / "log.csv"
    path.write_text("\n".join(rows) + "\n")
    mapping = {
        "time": "stamp_ms",
        **{f"motor.m{i}": f"m{i}" for i in range(1, 5)},
        **{f"gyro.{a}": f"g{a}" for a in "xyz"},
        **{f"acc.{a}": f"a{a}" for a in "xyz"},
        "quat.w": "qx",
        "quat.x": "qy",
        "quat.y": "qz",
        "quat.z": "qw",
    }
    log = L.read_csv(path, mapping=mapping, time_unit="ms", gyro_unit="deg_s", acc_unit="g", quat_order="xyzw")
    np.testing.assert_allclose(log.time, t)
    np.testing.assert_allclose(log.gyro[0], [math.pi / 2, 0, -math.pi])
    np.testing.assert_allclose(log.accel[0], [0, 0, L.STANDARD_GRAVITY])
    np.testing.assert_allclose(log.quat[0], [0.9950042, 0, 0, 0.0998334], atol=1e-7)  # scalar first now
    assert log.commands[3, 0] == 30003 and log.signals == ["quat", "gyro", "accel"]


def test_csv_canonical_names_and_errors(tmp_path):
    good = tmp_path / "good.csv"
    good.write_text(
        "time,motor.m1,motor.m2,motor.m3,motor.m4,gyro.x,gyro.y,gyro.z\n0,1,1,1,1,0,0,0\n0.01,1,1,1,1,0,0,0\n"
    )
    assert L.load_log(good).num_samples == 2
    cases = {
        "time,motor.m1\n0,1\n0.01,abc\n": r"row 3, column 'motor.m1': 'abc' is not a number",
        "time,gyro.x,gyro.y,gyro.z\n0,0,0,0\n0.1,0,0,0\n": r"missing required signals: rotor commands",
        "time,motor.m1,gyro.x\n0,1,0\n0.1,1,0\n": r"signal 'gyro' is incomplete: missing \['gyro.y', 'gyro.z'\]",
        "time,motor.m1\n0,1\n0,1\n": r"time not increasing at sample 1",
        "time,motor.m1\n": r"no data rows after the header",
        "": r"empty file",
    }
    for i, (text, match) in enumerate(cases.items()):
        p = tmp_path / f"bad{i}.csv"
        p.write_text(text)
        with pytest.raises(L.LogError, match=rf"bad{i}.csv: {match}"):
            L.load_log(p)
    with pytest.raises(L.LogError, match=r"mapping gyro.x=nope: no column 'nope'"):
        L.read_csv(good, mapping={"gyro.x": "nope"})


def test_npz_round_trip_and_unknown_format(tmp_path, sdlog):
    path, _, _ = sdlog
    log = L.read_sdlog(path)
    L.save_npz(tmp_path / "x.npz", log)
    back = L.load_log(tmp_path / "x.npz")
    np.testing.assert_array_equal(back.time, log.time)
    np.testing.assert_array_equal(back.gyro, log.gyro)
    assert back.command_unit == "pwm" and back.signals == log.signals
    (tmp_path / "x.txt").write_bytes(b"hello")
    with pytest.raises(L.LogError, match=r"x.txt: unknown log format: starts with 0x68"):
        L.load_log(tmp_path / "x.txt")
    with pytest.raises(L.LogError, match=r"missing.bin: cannot read"):
        L.load_log(tmp_path / "missing.bin")


def test_crazyflie_writer_round_trip(tmp_path):
    t = np.arange(100) * 0.002
    q = np.c_[np.cos(0.1 * t), np.zeros((100, 2)), np.sin(0.1 * t)]
    log = L.FlightLog(
        time=t,
        commands=np.full((100, 4), 40000.0),
        gyro=np.full((100, 3), 0.5),
        accel=np.full((100, 3), 9.0),
        pos=np.c_[t, t, t],
        quat=q,
    )
    L.write_crazyflie_log(tmp_path / "cf.bin", log, pose_every=5)
    back = L.read_sdlog(tmp_path / "cf.bin")
    assert back.signals == ["pos", "quat", "gyro", "accel"]
    np.testing.assert_allclose(back.gyro, 0.5, rtol=1e-6)
    np.testing.assert_allclose(back.accel, 9.0, rtol=1e-6)
    np.testing.assert_allclose(back.pos, log.pos[: back.num_samples], atol=1e-6)
    np.testing.assert_allclose(back.quat, q[: back.num_samples], atol=1e-6)


def test_flightlog_checks_shapes():
    t = np.arange(5) * 0.01
    with pytest.raises(L.LogError, match=r"gyro has shape \(5, 2\), expected \(5, 3\)"):
        L.FlightLog(time=t, commands=np.ones((5, 4)), gyro=np.ones((5, 2)))
    with pytest.raises(L.LogError, match=r"quat at sample 0 has norm 2.0000, expected unit quaternions"):
        L.FlightLog(time=t, commands=np.ones((5, 4)), quat=np.full((5, 4), 1.0))
    with pytest.raises(L.LogError, match=r"time has shape \(1,\), expected \(N,\) with N >= 2"):
        L.FlightLog(time=t[:1], commands=np.ones((1, 4)))


def test_firmware_log_names_need_no_mapping_and_are_reported(tmp_path):
    """A Crazyflie µSD log with the firmware's names: pwm.mI_pwm wins over motor.mI, mV become V."""
    rng = np.random.default_rng(3)
    n = 50
    t = 1.0 + np.arange(n) / 500.0
    pwm = {f"pwm.m{i}_pwm": rng.integers(30000, 50000, n).astype(float) for i in range(1, 5)}
    power = {f"motor.m{i}": rng.integers(20000, 30000, n).astype(float) for i in range(1, 5)}
    rpm = {f"rpm.m{i}": rng.uniform(15000, 18000, n) for i in range(1, 5)}
    gyro = {f"gyro.{a}": rng.normal(0, 20, n) for a in "xyz"}
    vbat = {"pm.vbatMV": np.linspace(4100, 3700, n)}
    est = {f"stateEstimate.{a}": rng.normal(0, 1, n) for a in ("x", "y", "z", "vx", "vy", "vz")}
    values = {**power, **pwm, **rpm, **gyro, **vbat, **est}
    codes = {k: ("H" if k.startswith(("pwm", "motor", "pm")) else "f") for k in values}
    path = tmp_path / "cf21_usd.bin"
    L.write_sdlog(path, [("fixedFrequency", t, values, codes)])
    log = L.read_sdlog(path)
    np.testing.assert_array_equal(log.commands, np.stack([pwm[f"pwm.m{i}_pwm"] for i in range(1, 5)], -1))
    np.testing.assert_allclose(log.rotor_speed[:, 2], rpm["rpm.m3"] * 2 * math.pi / 60, rtol=1e-6)
    np.testing.assert_allclose(log.vbat, np.round(vbat["pm.vbatMV"]) * 1e-3, rtol=1e-12)
    np.testing.assert_allclose(log.pos[:, 1], est["stateEstimate.y"], rtol=1e-6)
    assert log.meta["variables"]["motor.m1"] == "pwm.m1_pwm" and log.meta["variables"]["vbat"] == "pm.vbatMV"
    text = L.describe_variables(log)
    assert "commands <- pwm.m1_pwm..m4_pwm" in text and "vbat <- pm.vbatMV" in text
    assert "rotor_speed <- rpm.m1..m4" in text and "pos <- stateEstimate.x..z" in text
    # The on-board estimate the position controller acts on is the same stateEstimate (m, m/s); no ctrltarget here.
    np.testing.assert_allclose(log.pos_onboard[:, 0], est["stateEstimate.x"], rtol=1e-6)
    np.testing.assert_allclose(log.vel_onboard[:, 2], est["stateEstimate.vz"], rtol=1e-6)
    assert log.pos_setpoint is None
    # The position controller's set-point, ctrltarget.x/y/z (m), read as pos_setpoint.
    target = {f"ctrltarget.{a}": rng.normal(0, 1, n) for a in "xyz"}
    L.write_sdlog(path, [("fixedFrequency", t, {**values, **target}, {**codes, **{k: "f" for k in target}})])
    with_target = L.read_sdlog(path)
    np.testing.assert_allclose(
        with_target.pos_setpoint, np.column_stack([target[f"ctrltarget.{a}"] for a in "xyz"]), rtol=1e-6
    )
    assert "pos_setpoint <- ctrltarget.x..z" in L.describe_variables(with_target)
    # Without the PWM variables the controller's motor power is the command; --map still overrides.
    L.write_sdlog(path, [("fixedFrequency", t, {**power, **gyro}, codes)])
    np.testing.assert_array_equal(L.read_sdlog(path).commands[:, 0], power["motor.m1"])
    L.write_sdlog(path, [("fixedFrequency", t, values, codes)])
    mapped = L.read_sdlog(path, mapping={f"motor.m{i}": f"motor.m{i}" for i in range(1, 5)})
    np.testing.assert_array_equal(mapped.commands[:, 3], power["motor.m4"])


def test_estimator_angles_and_world_acceleration_in_firmware_units(tmp_path):
    """stateEstimate.roll/pitch/yaw (deg, pitch with the firmware's inverted sign) and .ax/ay/az (g, world frame,
    gravity removed) become roll/pitch/yaw in rad and acc_world in m/s²; the writer inverts the reader."""
    n = 60
    t = np.arange(n) * 0.01
    roll, pitch, yaw = 0.1 * np.sin(t), -0.05 + 0 * t, np.linspace(3.0, 3.3, n)  # yaw crosses +180 deg
    wrapped = np.angle(np.exp(1j * yaw))
    values = {
        "motor.m1": np.full(n, 4e4),
        "motor.m2": np.full(n, 4e4),
        "motor.m3": np.full(n, 4e4),
        "motor.m4": np.full(n, 4e4),
        "stateEstimate.roll": np.degrees(roll),
        "stateEstimate.pitch": -np.degrees(pitch),
        "stateEstimate.yaw": np.degrees(wrapped),
        "stateEstimate.ax": 0.1 + 0 * t,
        "stateEstimate.ay": 0 * t,
        "stateEstimate.az": -0.02 + 0 * t,
    }
    codes = {k: ("H" if k.startswith("motor") else "f") for k in values}
    L.write_sdlog(tmp_path / "pad.bin", [("fixedFrequency", t, values, codes)], version=2)
    log = L.read_sdlog(tmp_path / "pad.bin")
    assert log.signals == ["roll", "pitch", "yaw", "acc_world", "att_onboard"]
    np.testing.assert_allclose(log.att_onboard, np.column_stack([log.roll, log.pitch, log.yaw]))  # the same angles
    np.testing.assert_allclose(log.roll, roll, atol=1e-6)
    np.testing.assert_allclose(log.pitch, pitch, atol=1e-6)  # nose up is positive here, negative in the file
    np.testing.assert_allclose(log.acc_world, np.c_[0.1 + 0 * t, 0 * t, -0.02 + 0 * t] * L.STANDARD_GRAVITY, rtol=1e-6)
    assert "roll <- stateEstimate.roll" in L.describe_variables(log)
    euler, how = L.euler_estimate(log)
    assert how == {"roll": "logged", "pitch": "logged", "yaw": "logged"}
    np.testing.assert_allclose(euler[:, 2], yaw, atol=1e-6)  # unwrapped across ±180 deg
    L.write_crazyflie_log(tmp_path / "back.bin", log)
    back = L.read_sdlog(tmp_path / "back.bin")
    for name in ("roll", "pitch", "yaw", "acc_world"):
        np.testing.assert_allclose(getattr(back, name), getattr(log, name)[: back.num_samples], atol=1e-5)


def test_missing_tilt_angles_come_from_the_thrust_direction():
    """Body z of a known attitude, scaled to a specific force and minus gravity, is what the estimator logs as
    world acceleration; roll and pitch recovered from it to 1e-9 rad with the yaw logged."""
    from quadjax import rotations as rot

    rng = np.random.default_rng(0)
    n = 40
    euler = np.c_[rng.uniform(-0.6, 0.6, n), rng.uniform(-0.6, 0.6, n), rng.uniform(-3, 3, n)]
    R = np.asarray(rot.euler_to_rotmat(euler), float)
    f = 11.0 * R[:, :, 2]  # thrust along body z, any magnitude
    acc_world = f - np.array([0.0, 0.0, 9.80665])
    log = L.FlightLog(
        time=np.arange(n) * 0.01, commands=np.ones((n, 4)), yaw=np.unwrap(euler[:, 2]), acc_world=acc_world
    )
    got, how = L.euler_estimate(log)
    assert how == {"roll": "from acc_world", "pitch": "from acc_world", "yaw": "logged"}
    np.testing.assert_allclose(got[:, :2], euler[:, :2], atol=1e-9)
    got, how = L.euler_estimate(log.replace(yaw=None))
    assert how["yaw"] == "taken as 0" and np.all(got[:, 2] == 0.0)
    with pytest.raises(
        L.LogError,
        match=r"no attitude: the log has no quaternion and no roll or pitch angle, and "
        r"no world-frame acceleration",
    ):
        L.euler_estimate(log.replace(acc_world=None))


def test_fuzz_script_readers_and_command_lines():
    """A few hundred cases of benchmarks/fuzz.py (10 000 there): damaged logs of every format and random
    command lines give a log, a LogError naming the file, or exit 2 with a message -- never anything else."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz.py"
    spec = importlib.util.spec_from_file_location("fuzz", path)
    fuzz = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fuzz)
    res = fuzz.run(cases=400, cli=150, seed=11)
    assert not res["failures"], res["failures"][:5]
    assert res["counts"]["reader"]["ok"] > 20 and res["counts"]["reader"]["error"] > 200
    assert res["counts"]["cli"]["ok"] > 10 and res["counts"]["cli"]["error"] > 50


def test_csv_profiles_read_without_mapping(tmp_path):
    """A NanoBench header and one of Crazyflie variable names are read with their own units, no mapping."""
    t0 = 1772419726.25
    cols = ["t", "px", "py", "pz", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx_vicon", "wy_vicon", "wz_vicon"]
    cols += [f"imu_acc_{a}" for a in "xyz"] + [f"imu_gyro_{a}" for a in "xyz"]
    cols += [f"motor_motor_m{i}" for i in range(1, 5)] + ["est_stateEstimate_ax", "est_stateEstimate_ay"]
    cols += ["est_stateEstimate_az", "pwr_pm_vbat"]
    row = {"qz": 0.0998334, "qw": 0.9950042, "imu_acc_z": 1.0, "imu_gyro_x": 0.5, "wx_vicon": 9.0}
    row |= {f"motor_motor_m{i}": 40000 + i for i in range(1, 5)} | {"est_stateEstimate_ax": 0.1, "pwr_pm_vbat": 3.9}
    lines = [",".join(cols)]
    for k in range(5):
        lines.append(",".join(str(t0 + 0.01 * k if c == "t" else row.get(c, 0.0)) for c in cols))
    nb = tmp_path / "nanobench.csv"
    nb.write_text("\n".join(lines) + "\n")
    log = L.load_log(nb)
    assert log.meta["profile"] == "nanobench" and log.meta["time_origin_s"] == pytest.approx(t0)
    np.testing.assert_allclose(log.time, 0.01 * np.arange(5), atol=1e-6)  # from the first sample
    np.testing.assert_allclose(log.quat[0], [0.9950042, 0, 0, 0.0998334], atol=1e-7)  # scalar last in the file
    np.testing.assert_allclose(log.accel[0], [0, 0, L.STANDARD_GRAVITY])  # g -> m/s^2
    np.testing.assert_allclose(log.gyro[0], [0.5, 0, 0])  # already rad/s; not the world-frame Vicon rate
    np.testing.assert_allclose(log.acc_world[0], [0.1 * L.STANDARD_GRAVITY, 0, 0])
    assert log.commands[0].tolist() == [40001, 40002, 40003, 40004] and log.vbat[0] == 3.9
    assert "gyro <- imu_gyro_x..z" in L.describe_variables(log) and "(nanobench columns)" in L.describe_variables(log)
    with pytest.raises(ValueError, match=r"recognised as the 'nanobench' profile.*gyro_unit = 'deg_s'"):
        L.read_csv(nb, gyro_unit="deg_s")

    cf = tmp_path / "cflib.csv"
    header = "timestamp,motor.m1,motor.m2,motor.m3,motor.m4,gyro.x,gyro.y,gyro.z,acc.x,acc.y,acc.z,stateEstimate.pitch"
    cf.write_text(header + "\n0,1,2,3,4,90,0,0,0,0,1,10\n10,1,2,3,4,90,0,0,0,0,1,10\n")
    log = L.load_log(cf)
    assert log.meta["profile"] == "crazyflie" and "time_origin_s" not in log.meta
    np.testing.assert_allclose(log.time, [0.0, 0.01])  # cflib's timestamp is in ms
    np.testing.assert_allclose(log.gyro[0], [math.pi / 2, 0, 0])  # deg/s, the firmware's unit
    np.testing.assert_allclose(log.pitch[0], -math.radians(10))  # the firmware's pitch sign
    assert log.att_setpoint is None and log.att_onboard is None  # no controller.*; the angles incomplete
    # The attitude controller's set-point, named as cflib names it, in the same convention.
    sp = tmp_path / "setpoint.csv"
    header += ",stateEstimate.roll,stateEstimate.yaw,controller.roll,controller.pitch,controller.yaw"
    sp.write_text(header + "\n0,1,2,3,4,90,0,0,0,0,1,10,5,30,6,12,45\n10,1,2,3,4,90,0,0,0,0,1,10,5,30,7,12,45\n")
    log = L.load_log(sp)
    np.testing.assert_allclose(log.att_setpoint[0], np.radians([6, -12, 45]))
    np.testing.assert_allclose(log.att_onboard[0], np.radians([5, -10, 30]))
    assert "att_setpoint <- controller.roll..yaw" in L.describe_variables(log)
    plain = tmp_path / "plain.csv"
    plain.write_text("stamp,m1\n0,1\n1,1\n")
    with pytest.raises(L.LogError, match=r"missing required signal 'time'"):
        L.load_log(plain)  # no profile matches: read as canonical names, which it lacks


def test_nanobench_flights_read_with_no_mapping(nanobench):
    """Every visible NanoBench flight: the profile, SI units, the firmware's thrust command."""
    paths = sorted(nanobench.glob("*.csv"))
    assert len(paths) == 10
    for path in paths:
        log = L.load_log(path)
        assert log.meta["profile"] == "nanobench" and log.meta["command_law"] == "linear"
        # B9_trefoil_medium holds zeros in every pid_controller column: its set-point was not recorded.
        trefoil = path.stem.startswith("B9_")
        assert log.signals == [
            "pos", "vel", "quat", "gyro", "accel", "vbat", "acc_world", *([] if trefoil else ["att_setpoint"]),
            "att_onboard", "pos_setpoint", "pos_onboard", "vel_onboard",
        ]  # fmt: skip
        assert ("att_setpoint" in log.meta.get("not_recorded", {})) == trefoil
        assert log.time[0] == 0.0 and 10.0 < log.duration < 60.0
        on = log.commands.min(axis=1) > 1000
        # In flight: the accelerometer reads about g along body z (m/s^2, from g), the battery 2.7-4.2 V (it sags under load), the
        # rates are rad/s (RMS well below 1), and the hover command is where the firmware's thrust command sits.
        assert 9.0 < np.median(log.accel[on, 2]) < 10.6, path.name
        assert 2.7 < log.vbat[on].min() and log.vbat[on].max() < 4.25, path.name
        assert 0.05 < np.sqrt(np.mean(log.gyro[on, :2] ** 2)) < 1.0, path.name
        assert 45000 < np.median(log.commands[on]) < 62000, path.name
        # The on-board attitude is right-handed once read (the firmware's legacy pitch negated): its roll and
        # pitch follow the gyro's x and y with a slope near 1 (0.9-1.0 measured; -1 were the sign left as logged),
        # and the controller's set-point, in the same convention, tracks it (correlation 0.72-0.95 measured; 0.4-0.5
        # on the straight ramp, which hardly tilts).
        rate = np.gradient(log.att_onboard, log.time, axis=0)
        for ax in (0, 1):
            slope = np.polyfit(log.gyro[on, ax], rate[on, ax], 1)[0]
            assert 0.8 < slope < 1.1, (path.name, ax, slope)
            if not trefoil:
                corr = np.corrcoef(log.att_setpoint[on, ax], log.att_onboard[on, ax])[0, 1]
                assert corr > (0.3 if path.stem.startswith("B6_") else 0.7), (path.name, ax, corr)

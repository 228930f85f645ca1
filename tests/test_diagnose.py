"""quadjax diagnose: per-rotor thrust changes and the centre-of-mass shift from hover trim.

Synthetic flights with a known weak rotor or a known centre-of-mass offset (recovered within 2 % /
0.5 mm), and the real CrazyPAD flights (skipped where ../shared is absent): E8 with M3's propeller
cut by 3 mm and by 1 mm, E9 with M1 and M2 cut, E9 with a weight near M3.
"""

import json

import numpy as np
import pytest
from _vehicles import NOMINAL

from quadjax import rotations as rot
from quadjax.cli import main
from quadjax.sysid import diagnosis as G
from quadjax.sysid import identification as I
from quadjax.sysid import trim as T
from quadjax.sysid.logs import LogError, load_log
from quadjax.sysid.synthetic import Imperfections, SensorNoise, excitation_flight

NOISE = SensorNoise(gyro=0.02, accel=0.2, pos=5e-4, quat=5e-3)


def hover(seed, box=0.05, setpoint_every=5.0, name="hover", **imp):
    """20 s at 100 Hz, set-points within ±5 cm held 5 s, no excitation: a hover flight."""
    return excitation_flight(
        NOMINAL,
        duration=20.0,
        rate=100.0,
        excitation=0.0,
        box=box,
        setpoint_every=setpoint_every,
        max_yaw=0.1,
        noise=NOISE,
        imperfections=Imperfections(**imp),
        seed=seed,
        source=f"{name}{seed}",
    )


@pytest.fixture(scope="module")
def healthy():
    return [hover(k) for k in range(3)]


def test_a_rotor_ten_percent_weaker_is_found(healthy):
    weak = hover(10, motor_scale=(1.0, 1.0, 0.9, 1.0))
    d = G.diagnose(weak, healthy)
    change = [m["change"] for m in d.motors]
    assert change[2] == pytest.approx(-0.10, abs=0.02)
    np.testing.assert_allclose(np.delete(change, 2), 0.0, atol=0.02)
    assert d.motors[2]["significant"] and "the weakest" in d.motors[2]["verdict"]
    assert not any(m["significant"] for k, m in enumerate(d.motors) if k != 2)
    # A healthy flight against the others: nothing to report.
    d0 = G.diagnose(healthy[0], healthy[1:])
    assert not any(m["significant"] for m in d0.motors)


def test_a_centre_of_mass_offset_is_found(healthy):
    c = np.array([-2.0e-3, 2.2e-3])  # 3 mm towards the back-left rotor (M3)
    moved = hover(11, com_offset=tuple(c))
    d = G.diagnose(moved, healthy, arm_length=float(NOMINAL.arm_length))
    got = np.array([d.com_shift["x"], d.com_shift["y"]])
    np.testing.assert_allclose(got, c, atol=5e-4)
    assert d.com_shift["towards"] == "towards M3 (back-left)" and d.com_shift["significant"]
    # The yaw balance of a pure centre-of-mass shift stays within the healthy spread; the report says hover
    # alone cannot separate it from per-motor changes.
    assert abs(d.com_shift["yaw_balance"]) < 3 * max(d.com_shift["yaw_balance_healthy"], 1e-3)
    assert "cannot tell" in d.com_shift["note"]


def moving(seed, **imp):
    """20 s at 100 Hz, a new set-point within ±0.5 m every second: almost no steady hover (under 160 samples)."""
    return hover(seed, box=0.5, setpoint_every=1.0, name="moving", **imp)


def flagged(d):
    return {m["motor"]: m["change"] < 0 for m in d.motors if m["significant"]}


def test_a_flight_with_little_hover_is_diagnosed_from_its_manoeuvres(healthy):
    """Not refused: every airborne sample, its command² scaled to 1 g by the thrust its acceleration needs,
    gives the verdicts a long hover of the same vehicle gives (M3 10 % weak), and a healthy one reads 0."""
    still = G.diagnose(hover(10, motor_scale=(1.0, 1.0, 0.9, 1.0)), healthy, absolute=True)
    busy = moving(12, motor_scale=(1.0, 1.0, 0.9, 1.0))
    with pytest.raises(LogError, match="hover samples"):  # what the hover-only rule would have said
        _hover_only(busy)
    d = G.diagnose(busy, healthy, absolute=True)
    assert d.flight["trim"] == "flying" and any("too little steady hover" in n for n in d.notes)
    assert flagged(d) == flagged(still) == {3: True}
    assert d.motors[2]["change"] == pytest.approx(-0.10, abs=0.01)
    assert d.motors[2]["std"] > still.motors[2]["std"]  # the manoeuvres widen the uncertainty
    # A healthy vehicle's manoeuvres read within 1 % of its hover (against references this alike, 0.7 % on one
    # rotor already passes for significant: real healthy flights differ by 2-4 %).
    healthy_busy = G.diagnose(moving(15), healthy, absolute=True)
    assert max(abs(m["change"]) for m in healthy_busy.motors) < 0.01


def _hover_only(log):
    """The rule before manoeuvres were used: 160 hover samples or a refusal."""
    t = T.hover_trim(log)
    if t.kind != "hover":
        raise LogError(f"{log.source}: only {t.samples} hover samples")
    return t


def test_two_weak_rotors_read_absolute_with_the_others_unchanged(healthy):
    """M1 and M2 10 % weak: against the references' own thrust per command² both read -10 % and M3, M4
    unchanged; against the median rotor (the relative view) M3 and M4 would read 5 % "stronger"."""
    for log in (hover(13, motor_scale=(0.9, 0.9, 1.0, 1.0)), moving(14, motor_scale=(0.9, 0.9, 1.0, 1.0))):
        d = G.diagnose(log, healthy, absolute=True)
        change = np.array([m["change"] for m in d.motors])
        np.testing.assert_allclose(change, [-0.10, -0.10, 0.0, 0.0], atol=0.01)
        assert flagged(d) == {1: True, 2: True} and d.absolute and "absolute" in d.summary()
        np.testing.assert_allclose([m["change_relative"] for m in d.motors], [-0.053, -0.053, 0.053, 0.053], atol=0.01)
        # Neighbours' sums, blind to a yaw-moment change: M1+M2 -20 %, M2+M3 and M4+M1 -10 %, M3+M4 unchanged.
        assert [q["motors"] for q in d.pairs] == [[1, 2], [2, 3], [3, 4], [4, 1]]
        np.testing.assert_allclose([q["change"] for q in d.pairs], [-0.20, -0.10, 0.0, -0.10], atol=0.015)
        assert [q["significant"] for q in d.pairs] == [True, True, False, True]
        assert "M3+M4: " in d.summary() and "however a yaw-moment change is split" in d.pairs[0]["verdict"]
    rel = G.diagnose(hover(13, motor_scale=(0.9, 0.9, 1.0, 1.0)), healthy)
    assert rel.pairs == []  # relative changes carry the median rotor's normalisation: no sums
    assert flagged(rel) == {1: True, 2: True, 3: False, 4: False} and "median rotor" in rel.summary()


def test_neighbour_sums_are_blind_to_thrust_moved_between_the_diagonal_pairs():
    """Changes along the spins (a yaw-moment change) leave every neighbours' sum as it was; a layout that is not
    four rotors of alternating spin gets no sums."""
    from quadjax.layouts import get_layout, ring

    change = np.array([-0.20, -0.15, -0.05, 0.01])
    blocks = change + np.random.default_rng(0).normal(0, 0.01, (8, 4))
    yaw = 0.07 * np.array([1.0, -1.0, 1.0, -1.0])
    for name in ("x", "plus"):
        a, b = (
            G._yaw_free_pairs(get_layout(name), (c, blocks + (c - change)), [], [], 1, 8, 3.0, arm_length=0.046)
            for c in (change, change + yaw)
        )
        np.testing.assert_allclose([q["change"] for q in a], [q["change"] for q in b], atol=1e-15)
        np.testing.assert_allclose([q["std"] for q in a], [q["std"] for q in b], rtol=1e-12)
    assert G._yaw_free_pairs(ring(6), (np.zeros(6), np.zeros((8, 6))), [], [], 1, 8, 3.0, arm_length=0.046) == []


def test_a_centre_of_mass_offset_with_climbs_flags_no_rotor(healthy):
    """Healthy rotors, the centre of mass 3 mm towards M3, a flight of climbs, descents and moves: the collective
    thrust and the yaw balance stay the references', which a shift keeps and a damaged rotor does not, so the
    shift explains the trim (within 1 mm) and no rotor is flagged; a weak rotor is not taken for a shift."""
    c = np.array([-2.0e-3, 2.2e-3])
    for log in (moving(18, com_offset=tuple(c)), hover(11, com_offset=tuple(c))):
        d = G.diagnose(log, healthy, absolute=True, arm_length=float(NOMINAL.arm_length))
        np.testing.assert_allclose([d.com_shift["x"], d.com_shift["y"]], c, atol=1e-3)
        assert d.com_shift["explains_trim"] and flagged(d) == {} and "alone explains this trim" in d.com_shift["note"]
        assert abs(d.com_shift["collective"]) < 3 * d.com_shift["collective_std"]
        # Each neighbours' sum read as a shift towards the pair: the offset's projection on the back (M2+M3, 2.0 mm)
        # and the left side (M3+M4, 2.2 mm), away from the others, within 0.5 mm (first order; measured 1.6-2.6).
        shift = [q["shift_equivalent"] for q in d.pairs]
        np.testing.assert_allclose(shift, [-2.2e-3, 2.0e-3, 2.2e-3, -2.0e-3], atol=5e-4)
        assert "the smallest" not in d.summary()  # the shift explains it: no other reading offered
    weak = G.diagnose(hover(10, motor_scale=(1.0, 1.0, 0.9, 1.0)), healthy, absolute=True)
    assert not weak.com_shift["explains_trim"] and weak.com_shift["collective"] > 0.02 and flagged(weak) == {3: True}


def without_imu(log, yaw=True):
    """What a CrazyPAD-style log holds: position, the estimator's roll (and yaw) and world-frame acceleration."""
    e = np.asarray(rot.quat_to_euler(log.quat))
    acc_world = np.asarray(rot.quat_rotate(log.quat, log.accel)) - np.array([0.0, 0.0, float(NOMINAL.gravity)])
    return log.replace(
        quat=None, gyro=None, accel=None, roll=e[:, 0], yaw=e[:, 2] if yaw else None, acc_world=acc_world
    )


def test_identify_motor_scales_from_a_log_without_imu():
    """identify --fit motor_scale on a hover log with no gyro, accelerometer or quaternion: windows start from
    the logged roll/yaw and the pitch the world-frame acceleration implies; the weak rotor within 2 %."""
    log = without_imu(hover(10, motor_scale=(1.0, 1.0, 0.9, 1.0)))
    _, rep = I.identify(log, NOMINAL, ["motor_scale"], progress=False)
    s = np.array([rep.params[f"motor_scale_{k}"]["value"] for k in range(1, 5)])
    assert s[2] / np.delete(s, 2).mean() == pytest.approx(0.9, abs=0.02)
    assert all(rep.identifiability[f"motor_scale_{k}"] == "identified" for k in range(1, 5))
    assert rep.settings["signals"] == ["pos", "roll", "yaw", "acc_world"]
    assert any(
        "windows start from the logged angles (roll logged, pitch from acc_world, yaw logged)" in n
        for n in rep.identifiability["notes"]
    )


def real(shared_data, name):
    return load_log(shared_data / "crazypad-cf21-defects" / name)


def test_crazypad_e8_cut_propeller(shared_data):
    refs = [real(shared_data, f"normal/E8_log0{k}") for k in range(3)]
    d3 = G.diagnose(real(shared_data, "cut_M3_3mm/E8_log01"), refs)
    change = [m["change"] for m in d3.motors]
    assert int(np.argmin(change)) == 2 and d3.motors[2]["significant"]  # M3 the weakest, beyond the spread
    assert -0.16 < change[2] < -0.08
    d1 = G.diagnose(real(shared_data, "cut_M3_1mm/E8_log01"), refs)
    assert not any(m["significant"] for m in d1.motors)  # a 1 mm cut: within the healthy spread
    assert abs(d1.motors[2]["change"]) < 0.02


def test_crazypad_e9_two_cut_propellers_and_a_weight(shared_data):
    refs = [real(shared_data, f"normal/E9_log0{k}") for k in range(2)]
    d = G.diagnose(real(shared_data, "cut_M1_M2_3mm_each_blade/E9_log04"), refs)
    change = np.array([m["change"] for m in d.motors])
    assert set(np.argsort(change)[:2]) == {0, 1}  # M1 and M2 the two weakest
    assert d.motors[0]["significant"] and "weakest first: M1" in d.summary()
    w = G.diagnose(real(shared_data, "weight_W1_near_M3/E9_log04"), refs)
    assert w.com_shift["towards"] == "towards M3 (back-left)" and w.com_shift["significant"]
    assert "cannot tell" in w.com_shift["note"]  # hover alone: confounded with per-motor changes, and said so


def test_crazypad_every_flight_is_diagnosed_in_absolute_terms(shared_data):
    """Every visible flight against the other healthy flights of its vehicle, duty cycles scaled by the battery:
    none refused; E8's cut M3 weaker by more than 8 % in absolute terms, the weakest; E9's cut M1 and M2 both
    weaker, M4 unchanged (M3 reads 11 % weaker too: a yaw-moment change of the cut propellers moves thrust
    between the diagonal pairs, which hover cannot tell from a thrust change; docs/diagnose.md)."""
    from quadjax.sysid.battery import battery_scaled

    root = shared_data / "crazypad-cf21-defects"
    logs = {f"{p.parent.name}/{p.name}": battery_scaled(load_log(p)) for p in sorted(root.glob("*/E*"))}
    assert len(logs) == 9
    found = {}
    for name, log in logs.items():
        refs = [l for n, l in logs.items() if n.startswith(f"normal/{name.split('/')[1][:2]}") and n != name]
        found[name] = G.diagnose(log, refs, absolute=True)
    m3 = found["cut_M3_3mm/E8_log01"].motors
    assert m3[2]["change"] < -0.08 and m3[2]["significant"] and "the weakest" in m3[2]["verdict"]
    assert not any(m["significant"] for m in found["cut_M3_1mm/E8_log01"].motors)
    two = found["cut_M1_M2_3mm_each_blade/E9_log04"].motors
    assert all(two[k]["significant"] and two[k]["change"] < -0.15 for k in (0, 1))
    assert abs(two[3]["change"]) < 0.03 and not two[3]["significant"]
    # Relative to the median rotor, the same flight made the healthy M4 "stronger" by 16 %.
    assert two[3]["change_relative"] > 0.10
    assert not found["cut_M1_M2_3mm_each_blade/E9_log04"].com_shift["explains_trim"]  # the collective is 16 % off
    # What hover fixes however the cut propellers' yaw moments split (measured M1+M2 -41.9 %, M3+M4 -11.3 % ± 3.3):
    # M3 and M4 cannot both read unchanged against these references.
    sums = {tuple(q["motors"]): q for q in found["cut_M1_M2_3mm_each_blade/E9_log04"].pairs}
    assert sums[(1, 2)]["change"] < -0.35 and sums[(1, 2)]["significant"]
    assert -0.14 < sums[(3, 4)]["change"] < -0.08 and sums[(3, 4)]["significant"]
    # For M3 and M4 both to be unchanged: every rotor about 5.6 % weaker in that flight, or the centre of mass about
    # 1.8 mm towards them (docs/diagnose.md); the report says so for the smallest significant sum.
    assert sums[(3, 4)]["common_equivalent"] == pytest.approx(0.5 * sums[(3, 4)]["change"], rel=1e-12)
    assert 1.5e-3 < sums[(3, 4)]["shift_equivalent"] < 2.2e-3
    text = found["cut_M1_M2_3mm_each_blade/E9_log04"].summary()
    assert "the smallest, M3+M4, is also what M3 and M4 unchanged would read" in text and "mm towards M3 and M4" in text
    # The taped weight near M3: the collective and the yaw balance are the references', so the shift explains it.
    w = found["weight_W1_near_M3/E9_log04"]
    assert w.com_shift["explains_trim"] and w.com_shift["towards"] == "towards M3 (back-left)" and flagged(w) == {}


def test_identify_without_imu_on_crazypad(shared_data, capsys):
    """The per-motor scales that identify fits from a real IMU-less hover flight agree with its hover trim
    within 2 %; with the centre of mass fitted too, and no yaw in the log, it says the data do not determine
    them (in hover the two trade against each other; here they run off to values no trimmed vehicle has)."""
    import jax.numpy as jnp

    from quadjax import preset
    from quadjax.params import pwm_params

    log = real(shared_data, "normal/E8_log00")
    start = pwm_params(preset("crazyflie21", dtype=jnp.float64)).replace(mass=jnp.float64(0.033))
    _, rep = I.identify(log, start, ["C_F", "motor_scale"], progress=False)
    s = np.array([rep.params[f"motor_scale_{k}"]["value"] for k in range(1, 5)])
    np.testing.assert_allclose(s, T.hover_trim(log).scale, atol=0.02)
    path = shared_data / "crazypad-cf21-defects" / "cut_M3_3mm" / "E8_log01"
    assert main(["identify", str(path), "--mass", "0.033", "--fit", "motor_scale,com", "--quiet"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith(("com_", "motor_scale_"))}
    assert len(rows) == 6 and all(("poorly identified" in r or "not identified" in r) for r in rows.values())
    assert "stateEstimate.roll" in out and "yaw taken as 0" in out
    assert "acts only on yaw, so that part of the motor scales is not seen" in out


def test_cli_json_plot_and_errors(tmp_path, healthy, capsys):
    paths = []
    for k, log in enumerate([hover(10, motor_scale=(1.0, 1.0, 0.9, 1.0))] + healthy):
        p = tmp_path / f"f{k}.csv"
        cols = {
            "time": log.time,
            **{f"motor.m{i + 1}": log.commands[:, i] for i in range(4)},
            **{f"pos.{a}": log.pos[:, i] for i, a in enumerate("xyz")},
        }
        np.savetxt(p, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols), comments="")
        paths.append(str(p))
    rc = main(
        [
            "diagnose",
            paths[0],
            *sum((["--reference", p] for p in paths[1:]), []),
            "--mass",
            "0.027",
            "--motor-unit",
            "rpm",
            "--json",
            str(tmp_path / "d.json"),
            "--plot",
            str(tmp_path / "d.png"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "M3 (back-left): -" in out and "damaged propeller or motor? (the weakest)" in out
    assert "g per rotor" in out
    data = json.loads((tmp_path / "d.json").read_text())
    assert {"motors", "com_shift", "reference", "flight"} <= set(data)
    assert {"motor", "change", "std", "verdict"} <= set(data["motors"][2]) and data["motors"][2]["motor"] == 3
    assert {"x", "y", "std"} <= set(data["com_shift"]) and len(data["reference"]) == 3
    assert (tmp_path / "d.png").stat().st_size > 0
    # Bad input: a log without position or velocity, a log with too little hover, no reference.
    bare = tmp_path / "bare.csv"
    np.savetxt(
        bare,
        np.column_stack([healthy[0].time, healthy[0].commands]),
        delimiter=",",
        header="time,motor.m1,motor.m2,motor.m3,motor.m4",
        comments="",
    )
    assert main(["diagnose", str(bare), "--reference", paths[1], "--mass", "0.027", "--motor-unit", "rpm"]) == 2
    assert "no position or velocity" in capsys.readouterr().err
    short = healthy[0]
    # Too little steady hover is not refused: the trim comes from the airborne samples, and says so.
    assert T.hover_trim(short, max_speed=1e-4).kind == "flying" and T.hover_trim(short).kind == "hover"
    with pytest.raises(LogError, match=r"only \d+ airborne samples .* and \d+ of hover"):
        T.hover_trim(short, time_range=(5.0, 6.0))
    with pytest.raises(ValueError, match=r"no reference flight"):
        G.diagnose(short, [])
    with pytest.raises(SystemExit):
        main(["diagnose", paths[0], "--mass", "0.027"])

"""Find the damaged propeller: per-motor thrust and centre of mass from hover trim, against reference flights.

Method (steady-state trim, the first estimate of aircraft identification):

1. **Hover samples** of each flight: the vehicle airborne (``z`` above ``min_height`` over the flight's lowest point,
   where the log takes off or lands), slow (``|v| < max_speed``), the mean command above a quarter of the largest.
   Velocity comes from the log, or from its positions by central differences.
2. In steady hover the thrusts ``T_i = k_i u_i²`` (thrust per command² ``k_i``) balance the weight and the three
   torques: with the centre of mass at ``c`` and the yaw moment following each rotor's thrust (``M_i = κ T_i``, the
   same ``κ = C_M/C_F`` for every rotor: the documented assumption), ``Σ T_i = W``, ``Σ l y_i T_i = c_y W``,
   ``Σ l x_i T_i = c_x W``, ``Σ spin_i T_i = 0``. The commands pass a first-order motor lag of ``motor_tau`` s before
   they are squared: the rotors do not follow the controller's fast jitter, and its variance in ``mean(u²)`` would
   dilute every difference between rotors. Four equations, six unknowns (four ``k_i``, two ``c``): hover alone
   cannot tell a centre-of-mass shift from per-motor changes. A comparison with a reference flight of the same
   vehicle can, under one assumption at a time:
   - **motors changed, centre of mass not** (a chipped or cut propeller, a worn motor): the thrusts are what they
     were, so ``k_i ∝ 1/mean(u_i²)`` up to a common factor, and the change of each rotor's thrust per command² is
     ``r_i / median(r) - 1`` with ``r_i = mean(u_i²)_ref / mean(u_i²)_flight``: the median rotor the yardstick, so
     with one rotor changed the others read 0. With ``absolute=True`` the weight, the same in every flight, fixes
     the common factor instead (``r_i - 1``), and each pair of neighbouring rotors' summed change is reported too:
     a propeller's yaw-moment change moves thrust between the diagonal pairs, which no such sum sees.
   - **centre of mass moved, motors not** (a battery or deck shifted, a taped weight): the thrust shares become
     ``w_i ∝ 1/r_i`` and the centre of mass moved by ``l Σ (x_i, y_i) w_i`` (the reference's own offset cancels to
     first order). Its yaw balance ``Σ spin_i w_i`` should then stay 0; the report gives it as a check.
3. **Uncertainty**: each flight's hover samples are cut into ``blocks`` contiguous blocks; the spread of the
   per-block estimates gives the standard error of the flight. The **healthy spread** is the standard deviation of
   the rotors' changes between the reference flights (each against the others), pooled over the rotors (two or more
   references; with one, only the flight's own noise is known, and the report says so). A change is significant
   where it exceeds ``threshold`` times the combined standard deviation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from quadjax.layouts import get_layout
from quadjax.sysid.logs import FlightLog
from quadjax.sysid.trim import Trim, hover_trim

__all__ = [
    "Diagnosis",
    "POSITIONS_X",
    "diagnose",
]

#: Rotor positions in words, firmware numbering (Crazyflie X layout).
POSITIONS_X = {1: "front-right", 2: "back-right", 3: "back-left", 4: "front-left"}


@dataclasses.dataclass
class Diagnosis:
    """What :func:`diagnose` found. ``to_dict()`` is the JSON of ``quadjax diagnose --json``."""

    motors: list  # [{"motor", "position", "change", "std", "healthy_spread", "significant", "verdict"}]
    com_shift: dict  # {"x", "y", "std", "distance", "towards", "yaw_balance", "yaw_balance_healthy", "note"}
    reference: list  # [{"file", "samples", "scale"}]
    flight: dict  # {"file", "samples", "scale"}
    notes: list
    absolute: bool = False  # changes against the references' own thrust per command², not the median rotor
    pairs: list = dataclasses.field(default_factory=list)  # absolute: neighbours' sums, see _yaw_free_pairs

    def to_dict(self) -> dict:
        from quadjax.sysid.identification import jsonable

        return jsonable(dataclasses.asdict(self))

    def summary(self) -> str:
        lines = [
            f"flight {self.flight['file']} ({self.flight['samples']} hover samples) against "
            f"{len(self.reference)} reference flight(s)",
            "thrust per command² of each rotor, change against the reference "
            + (
                "(absolute: the collective thrust fixes the common factor):" if self.absolute else "(median rotor = 0):"
            ),
        ]
        for m in self.motors:
            lines.append(
                f"  M{m['motor']} ({m['position']}): {100 * m['change']:+.1f} % ± {100 * m['std']:.1f} % "
                f"-- {m['verdict']}"
            )
        ranked = sorted(self.motors, key=lambda m: m["change"])
        lines.append("weakest first: " + ", ".join(f"M{m['motor']} {100 * m['change']:+.1f} %" for m in ranked))
        c = self.com_shift
        lines.append(
            f"centre of mass, if the motors are unchanged: moved {1000 * c['distance']:.2f} mm "
            f"{c['towards']} (x {1000 * c['x']:+.2f} mm, y {1000 * c['y']:+.2f} mm, ± "
            f"{1000 * c['std']:.2f} mm); yaw balance {100 * c['yaw_balance']:+.1f} % "
            f"(healthy ±{100 * c['yaw_balance_healthy']:.1f} %)"
        )
        lines.append(f"  {c['note']}")
        if self.pairs:
            lines.append(
                "whatever a propeller's yaw moment does (it moves thrust between the diagonal pairs), hover fixes "
                "each pair of neighbouring rotors' summed change:"
            )
            for q in self.pairs:
                a, b = q["motors"]
                lines.append(f"  M{a}+M{b}: {100 * q['change']:+.1f} % ± {100 * q['std']:.1f} % -- {q['verdict']}")
            lines += _least_pair(self.pairs, self.com_shift)
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def _least_pair(pairs: list, com: dict) -> list[str]:
    """The summary's line on the smallest significant neighbours' sum: what else gives it with both rotors
    unchanged (where a centre-of-mass shift does not already explain the trim)."""
    sig = [q for q in pairs if q["significant"]]
    if not sig or com.get("explains_trim"):
        return []
    q = min(sig, key=lambda q: abs(q["change"]))
    a, b = q["motors"]
    common, shift = q["common_equivalent"], q["shift_equivalent"]
    return [
        f"  the smallest, M{a}+M{b}, is also what M{a} and M{b} unchanged would read if every rotor gave "
        f"about {100 * abs(common):.1f} % {'less' if common < 0 else 'more'} thrust per command² in this flight "
        "than in the references (the vehicle's mass, its battery, the motors' temperature) or the centre of mass "
        f"sat about {1000 * abs(shift):.1f} mm {'towards' if shift > 0 else 'away from'} M{a} and M{b}: hover cannot "
        "tell these apart (references flown with this flight's battery and mounting, or a log with the pitch angle "
        "or the gyro, can)"
    ]


def diagnose(
    flight: FlightLog,
    references: Sequence[FlightLog],
    *,
    layout: str = "x",
    arm_length: float = 0.046,
    threshold: float = 3.0,
    min_height: float = 0.15,
    max_speed: float = 0.1,
    blocks: int = 8,
    motor_tau: float = 0.05,
    absolute: bool = False,
) -> Diagnosis:
    """Compare the hover trim of ``flight`` with reference flights of the same vehicle (module docstring).

    ``absolute``: report each rotor's change against the references' own thrust per command² (the vehicle's
    weight, the same in every flight, and its acceleration fix the common factor), instead of against the
    median rotor: with two rotors damaged the healthy ones then read unchanged rather than "stronger". It
    needs the commands to mean the same thrust in every flight: a battery-compensated command, or PWM duty
    cycles scaled by the battery voltage (:func:`quadjax.sysid.battery.battery_scaled`). The relative change
    stays in each motor's ``change_relative``; the centre-of-mass view is the same either way.

    Raises:
      ValueError: no reference, logs with different rotor counts, a bad threshold.
      LogError: a log without enough hover (see :func:`hover_trim`).
    """
    references = list(references)
    if not references:
        raise ValueError("diagnose: no reference flight (give one or more flights of the same vehicle in health)")
    if not threshold > 0:
        raise ValueError(f"threshold = {threshold!r}: expected > 0")
    lay = get_layout(layout)
    n = lay.num_rotors
    for log in [flight, *references]:
        if log.num_rotors != n:
            raise ValueError(f"{log.source}: {log.num_rotors} rotor commands, layout {lay.name!r} has {n}")
    kw = dict(min_height=min_height, max_speed=max_speed, blocks=blocks, motor_tau=motor_tau)
    tf = hover_trim(flight, **kw)
    tr = [hover_trim(r, **kw) for r in references]
    notes: list[str] = []
    for t in [tf, *tr]:
        if t.kind == "flying":
            notes.append(
                f"{t.source}: too little steady hover; its trim is from all {t.samples} airborne samples, each "
                f"command² scaled to the thrust 1 g needs (the standard errors include the manoeuvres' scatter)"
            )
    change, block_change = _changes(tf, tr, absolute)[:2]
    # A trim from manoeuvres: its steadier and its busier half, and half and twice the motor lag, as alternatives.
    alternates = [
        tuple(_changes(dataclasses.replace(tf, mean_u2=h), tr, absolute)[0] for h in alt)
        for alt in (tf.halves, tf.lags)
        if alt is not None
    ]
    # Healthy spread: each reference against the others' mean, the same statistic.
    ref_changes = (
        [_changes(t, others, absolute)[0] for t, others in _each_against_the_others(tr)] if len(tr) >= 2 else []
    )
    std_flight, pooled = _uncertainty(block_change, alternates, ref_changes, len(tr), blocks)
    spread = np.full(n, pooled)
    if len(tr) < 2:
        notes.append(
            "one reference flight: the healthy spread between flights is unknown, only this flight's own "
            "noise is; give two or more references"
        )
    if absolute:
        notes.append(
            "changes are absolute: each rotor's thrust per command² against the references', the collective "
            "thrust the flights need fixing the common factor (the same mass and the same battery law in "
            "every flight: pass --battery for PWM duty-cycle commands); a yaw-moment change of a damaged "
            "propeller moves thrust between the diagonal pairs (M1+M3 against M2+M4), which hover cannot tell "
            "from thrust changes"
        )
    sigma = np.sqrt(std_flight**2 + spread**2)
    names = POSITIONS_X if lay.name == "x" and n == 4 else {}
    motors = _motor_rows(change, sigma, std_flight, spread, threshold, names, len(tr), absolute)
    relative = _changes(tf, tr, False)
    if absolute:
        for m, c in zip(motors, relative[0]):
            m["change_relative"] = float(c)  # against the median rotor, as without the collective thrust
    com = _com_reading(relative[2:], tr, lay, arm_length, names, threshold, blocks)
    if absolute and len(tr) >= 2:
        _shift_explains(com, motors, (change, block_change), tr, threshold, blocks)
    pairs = []
    if absolute:
        pairs = _yaw_free_pairs(
            lay, (change, block_change), alternates, ref_changes, len(tr), blocks, threshold, arm_length=arm_length
        )
    return Diagnosis(
        motors,
        com,
        [{"file": t.source, "samples": t.samples, "scale": t.scale.tolist(), "trim": t.kind} for t in tr],
        {"file": tf.source, "samples": tf.samples, "scale": tf.scale.tolist(), "trim": tf.kind},
        notes,
        absolute,
        pairs,
    )


def _yaw_free_pairs(
    lay, changes: tuple, alternates: list, ref_changes: list, refs: int, blocks: int, threshold, *, arm_length: float
):
    """Each pair of neighbouring rotors' summed change, its standard deviation and verdict, on four rotors of
    alternating spin (else ``[]``). A propeller's yaw-moment change moves thrust along the spins, from one diagonal
    pair to the other, with no force or roll and pitch torque: hover cannot tell it from thrust changes, but a sum
    of two neighbours is blind to it. The standard deviation is a rotor's statistic on the sum (the flight's
    blocks, its alternative trims, the references' spread pooled over the pairs).

    Each pair also carries what would give its sum with both its rotors unchanged (to first order): every rotor's
    thrust per command² changed alike by half the sum (``common_equivalent``: a heavier vehicle, the battery, warm
    motors), or the centre of mass moved towards the pair by ``shift_equivalent`` m. The pair's side carries
    ``W/2 (1 + c/h)`` with the centre of mass ``c`` towards it, ``h`` the distance of the pair's midpoint from the
    centre, so both its rotors read ``-c/h`` and their sum ``-2c/h``."""
    spin = np.asarray(lay.spin)
    n = len(spin)
    if n != 4 or not np.all(spin == spin[0] * np.array([1, -1, 1, -1])):
        return []
    change, block_change = changes
    idx = [(i, (i + 1) % n) for i in range(n)]
    pair = np.zeros((n, n))  # column k sums the changes of pair k
    for k, (i, j) in enumerate(idx):
        pair[[i, j], k] = 1.0
    std_flight, spread = _uncertainty(
        block_change @ pair,
        [(a @ pair, b @ pair) for a, b in alternates],
        [r @ pair for r in ref_changes],
        refs,
        blocks,
    )
    xy = np.asarray(lay.xy, float) * arm_length
    out = []
    for (i, j), c, sf in zip(idx, change @ pair, std_flight):
        c, std = float(c), math.sqrt(sf**2 + spread**2)
        h = float(np.linalg.norm(0.5 * (xy[i] + xy[j])))
        sig = abs(c) > threshold * std
        if not sig:
            verdict = _unchanged(refs)
        else:
            verdict = (
                f"{'weaker' if c < 0 else 'stronger'}: M{i + 1} or M{j + 1} (or both) changed, however a yaw-moment "
                "change is split between them"
            )
        out.append(
            {
                "motors": [i + 1, j + 1],
                "change": c,
                "std": std,
                "significant": bool(sig),
                "verdict": verdict,
                "common_equivalent": 0.5 * c,
                "shift_equivalent": -0.5 * c * h,
            }
        )
    return out


def _uncertainty(block_change, alternates: list, ref_changes: list, refs: int, blocks: int) -> tuple:
    """``(the flight's standard error per column, the healthy spread pooled over the columns)`` of changes (columns:
    the rotors, or sums of them): the spread of the flight's blocks, widened by half the difference of each pair of
    alternative trims; and the references' changes, each against the others (0 with fewer than two)."""
    std_flight = block_change.std(axis=0, ddof=1) / math.sqrt(blocks)
    for a, b in alternates:
        std_flight = np.sqrt(std_flight**2 + (0.5 * (a - b)) ** 2)
    if refs < 2:
        return std_flight, 0.0
    # A reference against the mean of the other K - 1 varies by sigma^2 K / (K - 1): undo the factor. Pooled over the
    # columns: from two or three flights one rotor's own spread is too uncertain to judge by.
    return std_flight, math.sqrt(np.mean(np.square(ref_changes)) * (refs - 1) / refs)


def _unchanged(refs: int) -> str:
    """The verdict of a change within its standard deviation: against the healthy spread with two or more
    references, against this flight's own noise with one."""
    return "within the healthy spread" if refs >= 2 else "no change beyond this flight's noise"


def _motor_rows(change, sigma, std_flight, spread, threshold: float, names: dict, refs: int, absolute: bool) -> list:
    """Each rotor's entry of :attr:`Diagnosis.motors`: its change, standard deviations and verdict."""
    motors = []
    weakest = int(np.argmin(change))
    for i in range(len(change)):
        sig = abs(change[i]) > threshold * sigma[i]
        if not sig:
            verdict = _unchanged(refs)
        elif change[i] < 0:
            verdict = "weaker, outside the healthy spread: damaged propeller or motor?"
        elif absolute:
            verdict = "stronger than in the reference flights, outside the healthy spread (a lighter vehicle?)"
        else:
            verdict = (
                "stronger than the median rotor, outside the healthy spread (the scales are relative: "
                "others may have weakened)"
            )
        if sig and i == weakest and change[i] < 0:
            verdict += " (the weakest)"
        motors.append(
            {
                "motor": i + 1,
                "position": names.get(i + 1, f"rotor {i + 1}"),
                "change": float(change[i]),
                "std": float(sigma[i]),
                "std_flight": float(std_flight[i]),
                "healthy_spread": float(spread[i]),
                "significant": bool(sig),
                "verdict": verdict,
            }
        )
    return motors


def _com_reading(ratios: tuple, tr: list, lay, arm_length: float, names: dict, threshold: float, blocks: int):
    """The centre-of-mass shift that explains the trim with the motors unchanged (thrust shares ``w_i ∝ 1/r_i``,
    free of the common factor; ``ratios`` the relative ratio and block ratios), its yaw balance and their healthy
    spreads (``yaw_sigma`` with the flight's blocks, for :func:`_shift_explains`)."""
    ratio, block_ratio = ratios
    xy = np.asarray(lay.xy, float) * arm_length
    spin = np.asarray(lay.spin, float)

    def com_of(r):
        w = (1.0 / r) / np.sum(1.0 / r)
        return w @ xy, float(spin @ w)

    (cx, cy), yaw_bal = com_of(ratio)
    blocks_c = np.array([com_of(b)[0] for b in block_ratio])
    std_c = float(np.sqrt(np.sum(blocks_c.std(axis=0, ddof=1) ** 2) / blocks))
    yaw_healthy = 0.0
    if len(tr) >= 2:
        ref_c, ref_yaw = zip(*(com_of(_changes(t, others, False)[2]) for t, others in _each_against_the_others(tr)))
        scale = (len(tr) - 1) / len(tr)
        std_c = float(math.sqrt(std_c**2 + np.mean(np.sum(np.square(ref_c), axis=1)) * scale))
        yaw_healthy = float(math.sqrt(np.mean(np.square(ref_yaw)) * scale))
    dist = float(math.hypot(cx, cy))
    if abs(yaw_bal) > threshold * max(yaw_healthy, 1e-12) and len(tr) >= 2:
        note = (
            "hover alone cannot tell a centre-of-mass shift from per-motor changes; here the yaw balance is "
            "off beyond the healthy spread, so a shift alone does not explain the trim: the motors (or their "
            "yaw moments) changed too"
        )
    else:
        note = (
            "hover alone cannot tell a centre-of-mass shift from per-motor changes: both explain this trim "
            "(climbs alone do not separate them, roll and pitch manoeuvres do: quadjax design --for com_x,com_y "
            "plans one, quadjax identify --fit motor_scale,com fits it)"
        )
    com = {
        "x": float(cx),
        "y": float(cy),
        "std": std_c,
        "distance": dist,
        "towards": _direction(cx, cy, xy, names) if dist > 0 else "nowhere",
        "significant": bool(dist > threshold * std_c),
        "yaw_balance": yaw_bal,
        "yaw_balance_healthy": yaw_healthy,
        "note": note,
    }
    if len(tr) >= 2:
        yaw_blocks = np.array([com_of(b)[1] for b in block_ratio])
        com["yaw_sigma"] = math.sqrt(yaw_blocks.var(ddof=1) / blocks + yaw_healthy**2)
    return com


def _shift_explains(com: dict, motors: list, absolute: tuple, tr: Sequence[Trim], threshold: float, blocks) -> None:
    """With absolute changes: does a centre-of-mass shift alone explain the trim? It moves thrust between the
    rotors but keeps their sum (the weight: ``mean(1 / r_i) = 1`` with ``r_i`` the absolute ratios, the thrust
    shares near 1/4) and the yaw balance. Where both stay within ``threshold`` standard deviations (the flight's
    blocks and the references' spread) and the shift is significant, the rotors' changes are its pattern, not
    damage: none is flagged, and ``com`` says so (``collective``, ``collective_std``, ``explains_trim``)."""
    ratio, block_ratio = absolute[0] + 1.0, absolute[1] + 1.0  # the absolute changes are ratio - 1
    coll = float(np.mean(1.0 / ratio) - 1.0)
    ref = [float(np.mean(1.0 / _changes(t, others, True)[2]) - 1.0) for t, others in _each_against_the_others(tr)]
    spread = np.mean(np.square(ref)) * (len(tr) - 1) / len(tr)
    sigma = math.sqrt(np.var(np.mean(1.0 / block_ratio, axis=1) - 1.0, ddof=1) / blocks + spread)
    explains = bool(
        com["significant"]
        and abs(coll) <= threshold * sigma
        and abs(com["yaw_balance"]) <= threshold * com["yaw_sigma"]
    )
    com.update(collective=coll, collective_std=sigma, explains_trim=explains)
    if explains:
        com["note"] = (
            "a centre-of-mass shift alone explains this trim: the collective thrust and the yaw balance are the "
            "references' (within their spread), as a shift keeps them and a damaged rotor does not; the rotors' "
            "changes are the shift's pattern, so none is flagged (hover cannot exclude rotor changes that mimic a "
            "shift exactly)"
        )
        for m in motors:
            if m["significant"]:
                m["significant"] = False
                m["verdict"] = "the centre-of-mass shift's pattern, not damage (see the centre of mass)"


def _each_against_the_others(tr: Sequence[Trim]) -> list[tuple[Trim, list]]:
    """``(reference, the other references)`` for each reference: the healthy spread's leave-one-out pairs."""
    return [(t, [o for j, o in enumerate(tr) if j != k]) for k, t in enumerate(tr)]


def _changes(tf: Trim, tr: Sequence[Trim], absolute: bool) -> tuple:
    """``(change, block changes, ratio, block ratios)`` of ``tf``'s thrust per command² against the mean of
    ``tr``: ``ratio_i = mean(u_i²)_ref / mean(u_i²)_flight``, relative (each flight's level normalised, the median
    rotor the yardstick) or absolute (``ratio - 1``)."""
    if absolute:  # per unit of the thrust each flight needed (hover trims; flying ones are per 1 g already)

        def per_weight(t: Trim, blocks: np.ndarray) -> np.ndarray:
            return blocks if t.need is None else blocks / t.need[:, None]

        ref = np.mean([per_weight(t, t.block_u2).mean(axis=0) for t in tr], axis=0)
        block = per_weight(tf, tf.block_u2)
        ratio, block_ratio = ref / block.mean(axis=0), ref[None] / block
        return ratio - 1.0, block_ratio - 1.0, ratio, block_ratio
    ref = np.mean([t.mean_u2 / np.mean(t.mean_u2) for t in tr], axis=0)  # each reference's level normalised
    ratio = ref / (tf.mean_u2 / np.mean(tf.mean_u2))
    block_ratio = ref[None] / (tf.block_u2 / tf.block_u2.mean(axis=1, keepdims=True))
    change = ratio / np.median(ratio) - 1.0
    return change, block_ratio / np.median(block_ratio, axis=1, keepdims=True) - 1.0, ratio, block_ratio


def _direction(cx: float, cy: float, xy: np.ndarray, names: dict) -> str:
    """``towards M3 (back-left)``: the rotor whose direction is nearest to the shift."""
    d = np.array([cx, cy]) / math.hypot(cx, cy)
    k = int(np.argmax(xy @ d / np.linalg.norm(xy, axis=1)))
    return f"towards M{k + 1}" + (f" ({names[k + 1]})" if k + 1 in names else "")

"""Parameter sets to compare: a preset or an identification JSON, in the logs' command unit, with the mass.

:func:`load_param_set` reads what ``quadjax evaluate --params`` and ``quadjax identify --preset`` accept;
:func:`params_from_json` the vehicle of an identification JSON alone.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Optional

import jax.numpy as jnp

from quadjax.params import PRESETS, Params, in_command_unit, params_from_dict, preset, validate_params
from quadjax.sysid.identification import DELAY

__all__ = ["ParamSet", "load_param_set", "params_from_json"]


@dataclasses.dataclass
class ParamSet:
    """A labelled parameter set to evaluate, with the transport delay of its commands (s).

    ``imu_drag``: the drag calibration of the vehicle's accelerometer the set was identified with
    (:func:`quadjax.sysid.logs.imu_drag`, from an identification JSON's ``dead_reckoning`` block), or None.
    ``battery_reference``: volts, for a set identified on commands scaled by the battery voltage
    (:func:`quadjax.sysid.battery.battery_scaled`, a JSON's ``battery`` block): it predicts logs scaled the
    same way; None for a set of raw commands.
    ``closed_loop``: the roll and pitch inertia and the attitude controller identified with the controller in
    the loop (a JSON's ``closed_loop`` block, :func:`quadjax.sysid.closed_loop.closed_loop_inertia`), or None:
    what ``quadjax evaluate --closed-loop`` predicts with.
    """

    label: str
    params: Params
    delay: float = 0.0
    source: str = ""
    imu_drag: Optional[dict] = None
    battery_reference: Optional[float] = None
    closed_loop: Optional[dict] = None


def load_param_set(
    spec: str, *, mass: float, command_unit: str, dtype: Any = jnp.float64, flag: str = "--params"
) -> ParamSet:
    """A preset name or a JSON written by ``quadjax identify --json``, in ``command_unit``, with this mass.

    ``flag`` names the option in the error messages (``--params`` of evaluate, ``--preset`` of identify).

    A JSON set keeps its fitted delay (a property of the vehicle's command
    path); per-flight nuisances (torque and accelerometer biases) are not
    carried over to other flights.

    Raises:
      ValueError: neither a preset nor a readable identification JSON, a JSON
        without its ``vehicle`` block, or a set that cannot be written in
        ``command_unit`` (PWM parameters against rotor-speed commands).
    """
    if not mass > 0:
        raise ValueError(f"mass = {mass!r} kg: expected > 0")
    path = Path(spec)
    delay, imu_drag, battery, closed = 0.0, None, None, None
    if spec in PRESETS:
        params, label, source = preset(spec, dtype=dtype), spec, f"preset {spec}"
    elif path.suffix.lower() == ".json" or path.exists():
        if not path.exists():
            raise ValueError(f"{flag} {spec!r}: no such file, and not a preset (presets: {sorted(PRESETS)})")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{flag} {spec}: not a readable JSON file: {e}") from None
        params = params_from_json(data, source=spec, dtype=dtype)
        label, source = path.stem, str(path)
        fitted = data.get("params", {}) if isinstance(data, dict) else {}
        fixed = data.get("fixed", {}) if isinstance(data, dict) else {}
        d = (fitted.get(DELAY) or fixed.get(DELAY) or {}).get("value")
        delay = float(d) if d is not None else 0.0
        dr = data.get("dead_reckoning") if isinstance(data, dict) else None
        if isinstance(dr, dict) and isinstance(dr.get("drag"), dict):
            imu_drag = dr["drag"]
        bat = data.get("battery") if isinstance(data, dict) else None
        if bat is not None:
            ref = bat.get("reference_v") if isinstance(bat, dict) else None
            if not (isinstance(ref, (int, float)) and math.isfinite(ref) and ref > 0):
                raise ValueError(f"{flag} {spec}: battery.reference_v = {ref!r}: expected a positive voltage")
            battery = float(ref)
        closed = _closed_loop_block(data.get("closed_loop") if isinstance(data, dict) else None, f"{flag} {spec}")
    else:
        raise ValueError(
            f"{flag} {spec!r}: not a preset (expected one of {sorted(PRESETS)}) "
            f"nor a JSON file written by quadjax identify --json"
        )
    params = params.replace(mass=jnp.asarray(mass, params.mass.dtype))
    try:
        params = in_command_unit(params, command_unit)
    except ValueError as e:
        raise ValueError(f"{flag} {spec}: cannot be evaluated with commands in {command_unit}: {e}") from None
    validate_params(params)
    return ParamSet(label, params, delay, source, imu_drag, battery, closed)


def _closed_loop_block(block: Any, where: str) -> Optional[dict]:
    """An identification JSON's ``closed_loop`` block, checked: None where it has none (or an empty one)."""
    if not block:
        return None
    ok = isinstance(block, dict) and isinstance(block.get("controller"), dict)
    for name in ("Ixx", "Iyy"):
        v = block.get(name, {}).get("value") if ok and isinstance(block.get(name), dict) else None
        ok = ok and isinstance(v, (int, float)) and math.isfinite(v) and v > 0
    if not ok:
        raise ValueError(
            f"{where}: closed_loop block without a positive Ixx and Iyy value and a controller: expected what "
            "quadjax identify --json writes"
        )
    return block


def params_from_json(data: Any, *, source: str = "<json>", dtype: Any = jnp.float64) -> Params:
    """The vehicle of an identification JSON (its ``vehicle`` block, see :func:`quadjax.params.params_from_dict`)."""
    veh = data.get("vehicle") if isinstance(data, dict) else None
    if not isinstance(veh, dict):
        raise ValueError(
            f"{source}: no 'vehicle' block (every parameter of the identified vehicle); "
            f"write it with quadjax identify --json"
        )
    return params_from_dict(veh, source=f"{source}: vehicle", dtype=dtype)

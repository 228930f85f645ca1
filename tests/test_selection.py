"""Term selection on the held-out windows keeps the term the vehicle has and drops the one it lacks."""

import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE

import quadjax as qj
from quadjax.sysid import selection as S
from quadjax.sysid.identification import problem as P
from quadjax.sysid.synthetic import excitation_flight


def test_selection_keeps_the_rotor_drag_moment_and_drops_a_rate_damping_the_vehicle_lacks():
    """A motion-capture flight of a vehicle with a rotor-drag moment (±5e-4 N s, NanoBench's size) and no rate
    damping: the moment lowers the held-out error most and is kept; the damping, which alone stands in for part
    of the moment, adds nothing on top of it and is dropped (measured: the moment alone −53 %, the damping alone
    −11 %, the damping on top of the moment +0.04 %; the moment recovered within 1.2 %), and the report says so."""
    vm = jnp.array([[0.0, 5e-4, 0.0], [-5e-4, 0.0, 0.0], [0.0, 0.0, 0.0]])
    true = TRUE.replace(velocity_moment=vm)
    log = excitation_flight(true, duration=3.0, model=qj.Model(aero_moments=True), controller_params=NOMINAL, seed=5)
    compiled = P._linearise_jit._cache_size()
    fitted, rep = S.select_terms(
        log,
        NOMINAL,
        ("C_F", "Ixx", "Iyy", "tau"),
        ["velocity_moment", "rate_damping"],
        fix={"Izz": float(TRUE.inertia[2])},
        progress=False,
    )
    # The four tries (base, each term, the damping on top of the moment) share one compiled Jacobian: every try
    # has the widest one's model terms and parameter-vector width (three programs before they did).
    assert P._linearise_jit._cache_size() - compiled <= 1
    assert rep.settings["model"]["aero_moments"]
    sel = rep.selection
    assert sel["kept"] == ["velocity_moment"] and sel["dropped"] == ["rate_damping"], sel
    first = {t["term"]: t["gain"] for t in sel["tried"] if t["added_to"] == sel["base"]}
    assert first["velocity_moment"] > 0.3 and first["rate_damping"] < first["velocity_moment"], sel
    on_top = [t for t in sel["tried"] if t["term"] == "rate_damping" and "velocity_moment" in t["added_to"]]
    assert len(on_top) == 1 and on_top[0]["gain"] < sel["min_gain"], sel
    np.testing.assert_allclose(np.asarray(fitted.velocity_moment)[[0, 1], [1, 0]], [5e-4, -5e-4], rtol=0.03)
    assert any(
        "term selection on the held-out windows" in n and "kept velocity_moment" in n
        for n in rep.identifiability["notes"]
    )
    assert rep.to_dict()["selection"]["kept"] == ["velocity_moment"]
    # Judged on another flight of the same vehicle instead: the selected set's body rates 0.2 s ahead there,
    # better than persistence's (the score --select-on uses).
    other = excitation_flight(true, duration=2.0, model=qj.Model(aero_moments=True), controller_params=NOMINAL, seed=6)
    err = S.other_flights_error(fitted, rep, [other], 0.2, 0.0)
    from quadjax.sysid.evaluation import ParamSet, evaluate

    ev = evaluate(other, [ParamSet("selected", fitted)], horizon=0.2)
    assert err == pytest.approx(ev.sets["selected"]["gyro_rmse"], rel=1e-9)
    assert err < 0.5 * ev.sets["persistence"]["gyro_rmse"], ev.sets
    with pytest.raises(ValueError, match="already in the fit"):
        S.select_terms(log, NOMINAL, ("C_F", "tau"), ["tau"], progress=False)
    with pytest.raises(ValueError, match="not fittable"):
        S.select_terms(log, NOMINAL, ("C_F", "tau"), ["wobble"], progress=False)

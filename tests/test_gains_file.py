"""Gains files: schema 2 written and read for every registered controller
(a user's included), schema 1 (jaxvs 0.1's files) still read, and every
malformed file refused with the field named."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxvs import control as C
from jaxvs import io

_C = np.asarray(C.PAPER_SURFACE_SCALE)


def _same(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("name", ["smc", "pbvs", "adaptive-smc"])
def test_every_built_in_controller_round_trips_exactly(tmp_path, name):
    ctrl = C.make_controller(name)
    params = ctrl.initial_params()
    path = io.save_gains(tmp_path / "g.json", params, controller=ctrl, metrics={"rms": [1.0] * 5})
    _same(io.load_gains(path), params)
    data = io.read_gains_file(path)
    assert data["schema_version"] == 2 and data["controller"]["name"] == name
    assert C.make_controller(*io.gains_controller(data)[:1], **io.gains_controller(data)[1]) == ctrl


def test_eps_is_stored_in_si_and_read_back_in_the_laws_surface_units(tmp_path):
    g = C.Gains.create(lambda_=[1.1, 1.2, 1.3, 0.7, 0.9], beta0=[0.13, 0.12, 0.11, 0.3, 0.25],
                       eps=[0.5, 0.4, 0.6, 0.38, 0.2], phi=0.1, margin=0.01)
    path = io.save_gains(tmp_path / "g.json", g)
    data = json.loads(path.read_text())
    np.testing.assert_allclose(data["params"]["eps"], np.asarray(g.eps) / _C, rtol=1e-15)  # m/s and rad/s
    np.testing.assert_allclose(data["derived"]["beta"], np.asarray(g.beta), rtol=1e-15)
    back = io.load_gains(path)
    np.testing.assert_allclose(np.asarray(back.eps), np.asarray(g.eps), rtol=2**-52)  # x / c * c: one rounding
    for k in ("lambda_", "beta0", "phi", "margin"):
        np.testing.assert_array_equal(np.asarray(getattr(back, k)), np.asarray(getattr(g, k)))
    # A law with another surface scale stores the same physical layer.
    si_law = C.make_controller("smc", surface_scale=[1.0] * 5)
    si = dataclasses.replace(g, eps=np.asarray(g.eps) / _C)
    path = io.save_gains(tmp_path / "si.json", si, controller=si_law)
    np.testing.assert_allclose(json.loads(path.read_text())["params"]["eps"], data["params"]["eps"], rtol=1e-15)
    assert io.gains_controller(io.read_gains_file(path))[1]["surface_scale"] == [1.0] * 5


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-8, 8), min_size=5, max_size=5), st.lists(st.floats(-8, 8), min_size=5, max_size=5),
       st.lists(st.floats(-8, 8), min_size=5, max_size=5), st.floats(0.0, 1.0))
def test_exported_gains_keep_the_lyapunov_condition_for_any_raw(tmp_path_factory, rl, rb, re, phi):
    with jax.enable_x64(True):
        g = C.Gains.from_raw(C.RawGains(np.asarray(rl), np.asarray(rb), np.asarray(re)), phi=phi)
        g = C.Gains(**{k: np.asarray(getattr(g, k), np.float64) for k in ("lambda_", "beta0", "eps", "phi", "margin")})
    path = io.save_gains(tmp_path_factory.mktemp("g") / "g.json", g)
    back = io.load_gains(path)
    assert np.all(np.asarray(back.beta) >= np.asarray(back.phi) + np.asarray(back.beta0))
    np.testing.assert_array_equal(np.asarray(back.beta0), np.asarray(g.beta0))
    np.testing.assert_allclose(np.asarray(back.eps), np.asarray(g.eps), rtol=2**-52)


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.update(schema="other"), "schema"),
    (lambda d: d.update(schema_version=99), "schema_version 99 is not supported"),
    (lambda d: d.update(extra=1), "unknown keys"),
    (lambda d: d.pop("params"), "missing keys"),
    (lambda d: d["params"].update(margin=[-0.1] * 5), "Gains.margin must be >= 0"),
    (lambda d: d["params"].update(eps=[0.5, 0.5, 0.5, 0.38]), r"params.eps must have shape \(5,\)"),
    (lambda d: d["params"].update(lambda_=[-1.0] * 5), "lambda_"),
    (lambda d: d["params"].update(lambda_=[1e300] * 5), "at most"),
    (lambda d: d["params"].update(eps=[True, 1, 1, 1, 1]), "params.eps"),
    (lambda d: d["params"].pop("phi"), "params must have exactly the keys"),
    (lambda d: d["params"].update(kp=[1.0] * 5), "params must have exactly the keys"),
    (lambda d: d["controller"].update(settings={"switch": "relay"}), "switch"),
    (lambda d: d["controller"].update(settings={"colour": "red"}), "does not take the settings"),
    (lambda d: d["controller"].update(name="pid-of-another-process"), "unknown controller 'pid-of-another-process'"),
    (lambda d: d.update(controller="smc"), "controller must be"),
    (lambda d: d.update(limits={"u_max": [1.0] * 5, "bogus": 1}), r"unknown keys \['bogus'\]"),
    (lambda d: d.update(limits={"u_max": [1.0] * 5, "source": 3}), "limits.source"),
    (lambda d: d.update(limits={"u_max": [1.0] * 5, "source": {"robot_name": 7}}), "robot_name"),
    (lambda d: d.update(limits={"u_max": [1.0] * 5, "discrete": "yes"}), "limits.discrete"),
    (lambda d: d.update(limits={"u_max": [1, 2, -3, 4, 5]}), "5 positive finite"),
    (lambda d: d.update(limits={"u_max": [1.0, 1.0, 0.2, 1.0, 1.0]}), r"exceeds limits.u_max on axes \['z'\]"),
    (lambda d: d.update(loop=[1]), "loop must be an object"),
])
def test_malformed_schema_2_files_are_refused(tmp_path, mutate, match):
    path = io.save_gains(tmp_path / "g.json", C.paper_gains("sat"))
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=match):
        io.load_gains(path)


def test_schema_1_files_keep_loading_with_their_meaning(v1_gains):
    smc = io.load_gains(v1_gains("gains_v1_smc"))
    _same(smc, C.paper_gains("sat"))
    assert io.gains_controller(io.read_gains_file(v1_gains("gains_v1_smc"))) == ("smc", {"law": "implicit", "switch": "sat"})
    assert io.tuned_robot(io.read_gains_file(v1_gains("gains_v1_smc"))) == "rv2aj_gantry"
    _same(io.load_gains(v1_gains("gains_v1_pbvs")), C.VISP_ADAPTIVE)
    # eps of a file written at surface scale 1 (eps / c) comes back in the paper's units.
    si = io.load_gains(v1_gains("gains_v1_si_scale"))
    np.testing.assert_allclose(np.asarray(si.eps), np.asarray(C.paper_gains("sat").eps), rtol=1e-12)
    assert io.gains_controller(io.read_gains_file(v1_gains("gains_v1_si_scale")))[1]["law"] == "paper"


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d["gains"].update(beta0=[0.5] * 5), "Lyapunov|beta must equal"),
    (lambda d: d["gains"].update(eps=[0.5, 0.5, 0.5, 0.38]), "5 finite numbers"),
    (lambda d: d["gains"].update(lambda_=[-1.0] * 5), "lambda_"),
    (lambda d: d["gains"].update(lambda_=[1e300] * 5), "at most"),
    (lambda d: d["gains"].update(eps=[True, 1, 1, 1, 1]), "gains.eps"),
    (lambda d: d.update(switch="relay"), "switch"),
    (lambda d: d.update(surface_scale=[True] * 5), "surface_scale"),
    (lambda d: d.update(surface_scale=[1e-300] * 5), "surface_scale"),
    (lambda d: d.update(schema_version=True), "schema_version"),
    (lambda d: d["limits"].update(beta_max=[1.0, 1.0, 0.2, 1.0, 1.0]), r"beta exceeds limits.beta_max on axes \['z'\]"),
    (lambda d: d.update(limits={"beta_max": [1.0] * 5, "source": 3}), "limits.source"),
    (lambda d: d.update(controller="pid"), "controller must be 'smc' or 'pbvs'"),
])
def test_malformed_schema_1_files_are_refused(v1_gains, mutate, match):
    with pytest.raises(ValueError, match=match):
        io.load_gains(v1_gains("gains_v1_smc", mutate))


def test_a_nan_and_a_failed_write_keep_the_previous_file(tmp_path):
    path = io.save_gains(tmp_path / "g.json", C.paper_gains("sat"))
    text = path.read_text()
    (tmp_path / "nan.json").write_text(text.replace("0.13", "NaN", 1))
    with pytest.raises(ValueError, match="non-finite"):
        io.load_gains(tmp_path / "nan.json")
    with pytest.raises(ValueError):
        io.save_gains(path, C.paper_gains("sat"), metrics={"rms": float("nan")})  # JSON refuses NaN
    with pytest.raises(ValueError, match=r"save_gains: the switching gain exceeds limits.u_max"):
        io.save_gains(path, C.paper_gains("sat"), limits={"u_max": [0.1] * 5})
    assert path.read_text() == text  # the previous file is intact
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".jaxvs-*"))


def test_save_gains_refuses_params_that_are_not_the_controllers(tmp_path):
    with pytest.raises(ValueError, match="one parameter set of 'smc'"):
        io.save_gains(tmp_path / "g.json", C.VISP_ADAPTIVE, controller="smc")
    batch = jax.tree_util.tree_map(lambda x: np.stack([x, x]), C.paper_gains("sat"))
    with pytest.raises(ValueError, match="one parameter set"):
        io.save_gains(tmp_path / "g.json", batch)
    with pytest.raises(ValueError, match="no registered controller's parameter class"):
        io.save_gains(tmp_path / "g.json", {"kp": np.ones(5)})
    with pytest.raises(ValueError, match="finite"):
        io.save_gains(tmp_path / "g.json", jax.tree_util.tree_map(lambda x: x + np.inf, C.paper_gains("sat")))  # no checks
    assert not (tmp_path / "g.json").exists()

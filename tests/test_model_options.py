"""Model options: the rotor (reflected) inertia on or off,
and joint damping, applied to the simulated plant and to the controller's
model alike.

The default keeps the model files' rotor inertia (models/iiwa14.sdf:
rotor_inertia * gear_ratio^2 = 3.38 kg m^2 on joints 1-4) and their damping
(zero for the iiwa)."""

import json

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.resources import model_path
from dualarm_drake.station.scene import ARM_JOINTS, ModelOptions, add_arms
from dualarm_drake.station.station import MakeDualArmStation, StationConfig

PARAMS = json.loads(model_path("iiwa14_parameters.json").read_text())
# gear_ratio^2 * rotor_inertia of each iiwa joint, from the parameter table (closed form).
RHO = np.array([PARAMS["joints"][n]["rotor_inertia"] * PARAMS["joints"][n]["gear_ratio"] ** 2 for n in ARM_JOINTS])


def _mass_matrix(plant, q):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.CalcMassMatrix(context)


@pytest.fixture(scope="module")
def stations():
    return {on: MakeDualArmStation(StationConfig(rotor_inertia=on)) for on in (True, False)}


def test_the_default_carries_the_tables_reflected_inertia():
    assert StationConfig().rotor_inertia is True and StationConfig().joint_damping is None
    np.testing.assert_allclose(RHO[:4], 0.0001321 * 160.0 ** 2)  # 3.38 kg m^2 on joints 1-4
    assert RHO[:4].min() > 3.3


def test_rotor_inertia_grows_the_mass_matrix_diagonal_by_exactly_the_reflected_inertia(stations):
    on, off = stations[True], stations[False]
    q = on.q0 + np.linspace(-0.3, 0.3, 14)
    for plant_on, plant_off in ((on.plant, off.plant), (on.control_model.plant, off.control_model.plant)):
        dM = _mass_matrix(plant_on, q) - _mass_matrix(plant_off, q)
        np.testing.assert_allclose(dM, np.diag(np.r_[RHO, RHO]), rtol=0, atol=1e-12)
    # Both closed-chain solves agree: the rotors change no kinematics.
    np.testing.assert_allclose(on.q0, off.q0, atol=1e-12)


def test_the_controller_model_has_the_stations_rotors_and_damping():
    parts = MakeDualArmStation(StationConfig(rotor_inertia=False, joint_damping=[0.7]))
    for plant in (parts.plant, parts.control_model.plant):
        for instance_name, joints in zip(parts.arm_names, parts.arms.joint_names):
            instance = plant.GetModelInstanceByName(instance_name)
            for name in joints:
                assert plant.GetJointByName(name, instance).default_damping() == 0.7
                assert plant.GetJointActuatorByName(name, instance).default_reflected_inertia() == 0.0


def _one_step_velocity(options, q, v, dt=0.001):
    """v after one SAP step of the two arms alone (no object), zero actuation."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=dt, discrete_contact_approximation="sap"), builder)
    add_arms(plant, options=options)
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.get_actuation_input_port().FixValue(context, np.zeros(14))
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    simulator.AdvanceTo(dt)
    return plant.GetVelocities(context), _mass_matrix(plant, q)


@pytest.mark.parametrize("damping", [2.5, list(np.linspace(0.5, 4.0, 14))], ids=["scalar", "per-joint"])
def test_joint_damping_is_the_torque_minus_d_v_in_a_simulator_step(damping):
    """SAP takes damping implicitly: M (v_d - v_0) = -dt D v_d between the damped
    and the undamped step from one state, so the measured damping torque
    M (v_d - v_0) / dt is -D v_d."""
    dt = 0.001
    q = MakeDualArmStation().q0
    v = np.linspace(-1.0, 1.0, 14)
    v_damped, M = _one_step_velocity(ModelOptions(joint_damping=damping), q, v, dt)
    v_free, _ = _one_step_velocity(ModelOptions(), q, v, dt)
    d = np.broadcast_to(np.asarray(damping, dtype=float), (14,))
    tau_damping = M @ (v_damped - v_free) / dt
    assert np.abs(d * v_damped).max() > 0.5  # a torque well above the rounding
    np.testing.assert_allclose(tau_damping, -d * v_damped, rtol=0, atol=1e-8 * np.abs(d * v_damped).max())


def test_bad_options_name_the_field():
    with pytest.raises(ValueError, match="joint_damping must be non-negative and finite"):
        ControlModel(options=ModelOptions(joint_damping=-1.0))
    with pytest.raises(ValueError, match=r"joint_damping must be a number or 14 numbers .*got 3"):
        ControlModel(options=ModelOptions(joint_damping=[1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="rotor_inertia must be true or false"):
        ControlModel(options=ModelOptions(rotor_inertia="yes"))

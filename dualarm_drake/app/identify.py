"""`dualarm identify`: excite the held object, identify its inertial parameters, report them.

The excitation trajectory is built from the scenario's station: from the
initial absolute pose, rotations of +-`angle_deg` about the absolute frame's
x, y and z axes and translations of +-`shift` along x, y and z, each out and
back (one quintic segment each way) (systems.reference), the relative pose held, after a rest of
`rest` s (the static part, which alone tells m and m c across gravity).
Before the run it is checked along the whole path (every `check_dt` s):
the closed chain is solved there (the workspace), the joints stay within
their position limits, the joint velocities (finite differences of the
solved q) within the velocity limits, and the joint torques of holding and
accelerating the arms and the object (the arms' M qdd + C + g plus J^T W# of
the object's wrench, (3.34)) within `torque_fraction` of the effort limits;
the first violation is refused naming the limit, the joint and the time.

The scenario's controller (with the inertia feed-forward switched on, so the
arms follow), its faults (the wrist's noise and bias reach the identifier as
they reach the controller) and its object are used; the scenario's object
values are the identifier's prior and the values printed beside the estimate.
"""

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from dualarm_drake.app.scenario import Scenario, ScenarioError, load_scenario, validate_scenario
from dualarm_drake.diagram.clik_alone import run_clik
from dualarm_drake.diagram.faults import AddDualArmLoopWithFaults
from dualarm_drake.diagram.loop import WaypointSetPoint, initial_task_state
from dualarm_drake.math.cooperative import grasp_poses_from_task
from dualarm_drake.math.grasp import W_pinv_times
from dualarm_drake.math.inertial import N_PARAMETERS, PARAMETER_NAMES
from dualarm_drake.station.closed_chain_ik import UnreachableError, solve_grasp_configuration
from dualarm_drake.station.station import MakeDualArmStation
from dualarm_drake.systems.object_identification import (
    IdentificationConfig,
    ObjectIdentifier,
    station_prior,
    values_in_object_frame,
)
from dualarm_drake.systems.reference import TaskSpaceReference
from dualarm_drake.systems.waypoints import Waypoint


@dataclass
class ExcitationConfig:
    """The excitation trajectory (module docstring)."""

    angle_deg: float = 7.0  # rotation about each axis of the absolute frame (deg)
    shift: float = 0.05  # translation along each world axis (m)
    segment: float = 0.6  # duration of each out and back segment (s)
    rest: float = 0.5  # the rest before the motion (s)
    settle: float = 0.5  # the rest after it (s)
    check_dt: float = 0.02  # spacing of the limit check (s)
    torque_fraction: float = 0.9  # share of the effort limits the check allows

    def validate(self):
        for name in ("angle_deg", "shift", "segment", "rest", "settle", "check_dt", "torque_fraction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"excitation.{name} must be a positive number, got {v!r}")
        if self.torque_fraction > 1:
            raise ScenarioError(f"excitation.torque_fraction must lie in (0, 1], got {self.torque_fraction}")
        return self


def excitation_waypoints(x0, config: ExcitationConfig) -> list:
    """The excitation trajectory as waypoints from the task state x0 (module docstring)."""
    rpy0 = RollPitchYaw(RotationMatrix(x0.R_a)).vector()
    p0 = np.asarray(x0.p_a, dtype=float)
    R0 = RotationMatrix(x0.R_a)
    points = [Waypoint(duration=config.rest, p_Wa=list(p0), rpy_Wa_deg=list(np.degrees(rpy0)), name="rest")]
    angle = math.radians(config.angle_deg)
    from pydrake.common.eigen_geometry import AngleAxis

    for axis, label in zip(np.eye(3), "xyz"):
        for sign, tag in ((1, "+"), (-1, "-")):
            R = R0 @ RotationMatrix(AngleAxis(sign * angle, axis))  # about the absolute frame's axis
            points.append(Waypoint(duration=config.segment, rpy_Wa_deg=list(np.degrees(RollPitchYaw(R).vector())),
                                   name=f"rotate {tag}{label}"))
            points.append(Waypoint(duration=config.segment, rpy_Wa_deg=list(np.degrees(rpy0)), name=f"back {label}"))
    for axis, label in zip(np.eye(3), "xyz"):
        for sign, tag in ((1, "+"), (-1, "-")):
            points.append(Waypoint(duration=config.segment, p_Wa=list(p0 + sign * config.shift * axis),
                                   name=f"shift {tag}{label}"))
            points.append(Waypoint(duration=config.segment, p_Wa=list(p0), name=f"back {label}"))
    points.append(Waypoint(duration=config.settle, name="settle"))
    return points


def check_excitation(station, x0, waypoints, clik_config, config: ExcitationConfig) -> float:
    """Refuses (ScenarioError naming the limit, joint and time) a trajectory that leaves the
    workspace or the joint position, velocity or torque limits (module docstring); returns
    the largest share of an effort limit used."""
    model = station.control_model
    reference = TaskSpaceReference(x0, waypoints)
    q = station.q0
    for t, wp in zip(reference.waypoint_times()[1:], (w.name for w in waypoints)):
        ref = reference.reference_at(t)
        (p1, R1), (p2, R2) = grasp_poses_from_task(ref.p_ad, ref.R_ad, ref.p_rd_a, ref.R_rd1)
        try:
            q = solve_grasp_configuration(model, RigidTransform(RotationMatrix(R1), p1),
                                          RigidTransform(RotationMatrix(R2), p2), seeds=[q, station.q0])
        except UnreachableError as e:
            raise ScenarioError(f"the excitation trajectory leaves the workspace at '{wp}' (t = {t:.2f} s): "
                                f"{e}") from None
    # The joint motion the controller will be asked for: the CLIK's own q_d, qdot_d.
    run = run_clik(model, clik_config, station.q0, reference.reference_at, reference.waypoint_times()[-1],
                   time_step=station.plant.time_step())
    t, q_d, qdot_d = run["t"], run["q_d"], run["qdot_d"]
    for k, i in _first_violation(q_d < model.q_lower, q_d > model.q_upper):
        raise ScenarioError(f"the excitation trajectory passes the position limit of {model.joint_label(i)} at "
                            f"t = {t[k]:.2f} s ({q_d[k, i]:.3f} rad, limits [{model.q_lower[i]:.3f}, "
                            f"{model.q_upper[i]:.3f}])")
    for k, i in _first_violation(np.abs(qdot_d) > model.v_upper):
        raise ScenarioError(f"the excitation trajectory exceeds the velocity limit of {model.joint_label(i)} at "
                            f"t = {t[k]:.2f} s ({abs(qdot_d[k, i]):.3f} > {model.v_upper[i]:.3f} rad/s)")
    e_max = float(np.max(np.abs(run["e"])))
    if e_max > CLIK_ERROR_LIMIT:
        raise ScenarioError(f"the CLIK cannot follow the excitation trajectory (task error {e_max:.2g} > "
                            f"{CLIK_ERROR_LIMIT}): it leaves the workspace")
    return _check_torques(station, t, q_d, qdot_d, config)


#: The CLIK's task error (m, rad) beyond which the trajectory counts as out of the workspace.
CLIK_ERROR_LIMIT = 1e-3


def _first_violation(*masks):
    """(sample, joint) of the first True entry of the masks (at most one pair)."""
    mask = np.logical_or.reduce(masks)
    hits = np.argwhere(mask)
    return [tuple(hits[0])] if len(hits) else []


def _check_torques(station, t, q_d, qdot_d, config: ExcitationConfig) -> float:
    """The torques of the motion (module docstring) every config.check_dt s, against the limits."""
    model = station.control_model
    context = model.CreateDefaultContext()
    obj = station.config.object
    g_W = np.array(model.plant.gravity_field().gravity_vector())
    dt = float(t[1] - t[0])
    step = max(1, int(round(config.check_dt / dt)))
    qddot_d = np.gradient(qdot_d, dt, axis=0)
    forces = _no_forces(model.plant)
    worst = 0.0
    for k in range(0, len(t), step):
        model.plant.SetPositions(context, q_d[k])
        model.plant.SetVelocities(context, qdot_d[k])
        kin = model.calc(context, with_dynamics=True)
        tau = model.plant.CalcInverseDynamics(context, qddot_d[k], forces) + kin.g
        # The object's share: W# [m (a_c - g); 0] about its centre of mass (3.34), a_c ~ grasp 1's acceleration.
        p_Wo = kin.X_WG1 @ (station.X_OT1.inverse() @ np.asarray(obj.p_OoOcm_O, dtype=float))  # kin's G1 is T1
        a_o = kin.J_WG1[:3] @ qddot_d[k][model.arm_slices[0]]
        h = W_pinv_times(kin.X_WG1.translation(), kin.X_WG2.translation(), p_Wo,
                         np.concatenate((obj.mass * (a_o - g_W), np.zeros(3))))
        tau = tau + kin.J.T @ h
        share = np.abs(tau) / model.effort_limits
        worst = max(worst, float(share.max()))
        for i in np.flatnonzero(share > config.torque_fraction):
            raise ScenarioError(f"the excitation trajectory needs {abs(tau[i]):.1f} N m at {model.joint_label(i)} at "
                                f"t = {t[k]:.2f} s, over {config.torque_fraction:.0%} of its effort limit "
                                f"{model.effort_limits[i]:.1f} N m")
    return worst


def _no_forces(plant):
    from pydrake.multibody.tree import MultibodyForces

    return MultibodyForces(plant)


@dataclass
class IdentifyResult:
    times: np.ndarray  # (k,) s
    estimates: np.ndarray  # (k, 43): ObjectIdentification.vector over time
    final: object  # ObjectIdentification at the end
    truth: np.ndarray  # the scenario's theta (T1, about p_1)
    X_OT1: RigidTransform  # the identifier's frame, task frame T1, on the object
    torque_share: float  # the largest share of an effort limit in the check


def run_identification(scenario: Scenario, excitation: ExcitationConfig | None = None,
                       identification: IdentificationConfig | None = None, theta_0=None, sigma_0=None,
                       log_period: float = 0.01) -> IdentifyResult:
    """Runs the excitation trajectory on the scenario's station with an identifier in the
    loop; theta_0 / sigma_0 default to `station_prior` (the scenario's object)."""
    excitation = (excitation or ExcitationConfig()).validate()
    identification = identification or IdentificationConfig()
    validate_scenario(scenario)
    station = MakeDualArmStation(scenario.station)
    prior, prior_sigma = station_prior(station)
    theta_0 = prior if theta_0 is None else theta_0
    sigma_0 = prior_sigma if sigma_0 is None else sigma_0
    x0 = initial_task_state(station)
    waypoints = excitation_waypoints(x0, excitation)
    torque_share = check_excitation(station, x0, waypoints, scenario.clik, excitation)
    period = station.plant.time_step()
    identifier = ObjectIdentifier(station.control_model, identification, period, theta_0, sigma_0)
    builder = DiagramBuilder()
    controller = replace(scenario.controller, inertia_feedforward=True)
    loop, _ = AddDualArmLoopWithFaults(builder, station, controller, WaypointSetPoint(waypoints, x0), scenario.faults,
                                       clik_config=scenario.clik, estimator=False, monitor=False,
                                       identifier=identifier)
    logger = builder.AddSystem(VectorLogSink(identifier.get_estimate_output_port().size(), log_period))
    builder.Connect(identifier.get_estimate_output_port(), logger.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    duration = sum(w.duration for w in waypoints)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(simulator.get_context())
    final = identifier.identification(identifier.GetMyContextFromRoot(simulator.get_context()))
    return IdentifyResult(log.sample_times(), log.data().T, final, prior, station.X_OT1, torque_share)


def report(result: IdentifyResult) -> dict:
    """identified.json's content: mass, com (O, m), inertia (3x3 about the COM, O, kg m^2),
    each with its standard deviation and the scenario's value; the ten parameters (T1, about
    p_1) with theirs, and which of them the data tell.  An unexcited quantity has value None."""
    final = result.final
    known = final.known
    mass, com, inertia = values_in_object_frame(final.theta, result.X_OT1)
    m0, com0, inertia0 = values_in_object_frame(result.truth, result.X_OT1)
    std_m, std_com, std_I = object_frame_std(final, result.X_OT1)
    com_known = bool(known[0] and np.all(known[1:4]))
    inertia_known = bool(com_known and np.all(known[4:]))
    return {
        "frame": "object frame O; inertia about the centre of mass",
        "mass": {"value": float(mass) if known[0] else None, "std": float(std_m), "scenario": float(m0)},
        "com": {"value": com.tolist() if com_known else None, "std": std_com.tolist(), "scenario": com0.tolist()},
        "inertia": {"value": inertia.tolist() if inertia_known else None, "std": std_I.tolist(),
                    "scenario": inertia0.tolist()},
        "parameters_T1": [
            {"name": name, "value": float(final.theta[i]) if known[i] else None, "std": float(final.std[i]),
             "scenario": float(result.truth[i]), "excitation": float(final.excitation[i]), "known": bool(known[i])}
            for i, name in enumerate(PARAMETER_NAMES)],
        "projected": bool(final.projected),
        "condition": float(final.condition) if math.isfinite(final.condition) else None,
        "samples": int(final.samples),
        "torque_share": result.torque_share,
    }


def object_frame_std(final, X_OT1, samples: int = 2000, seed: int = 0):
    """Standard deviations of mass, COM (O) and inertia about the COM (O), by sampling the
    parameters' Gaussian (the estimate's covariance) through the nonlinear map."""
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(final.theta, final.covariance, size=samples, method="eigh")
    draws = draws[draws[:, 0] > 0]
    values = [values_in_object_frame(th, X_OT1) for th in draws]
    return (float(np.std([v[0] for v in values])), np.std([v[1] for v in values], axis=0),
            np.std([v[2] for v in values], axis=0))


def station_object_yaml(rep: dict) -> str:
    """The `station.object` block of the identified values (to paste into a scenario)."""
    I_cm = np.asarray(rep["inertia"]["value"])
    entries = [I_cm[0, 0], I_cm[1, 1], I_cm[2, 2], I_cm[0, 1], I_cm[0, 2], I_cm[1, 2]]
    return ("station:\n  object:\n"
            f"    mass: {rep['mass']['value']:.6g}\n"
            f"    p_OoOcm_O: [{', '.join(f'{x:.6g}' for x in rep['com']['value'])}]\n"
            f"    I_OcmOcm_O: [{', '.join(f'{x:.6g}' for x in entries)}]  # Ixx, Iyy, Izz, Ixy, Ixz, Iyz\n")


def format_report(rep: dict) -> str:
    """The ten parameters (T1, about p_1) with standard deviations beside the scenario's values."""
    lines = [f"{'parameter':<10}{'estimate':>14}{'std':>12}{'scenario':>14}{'excitation':>12}"]
    for p in rep["parameters_T1"]:
        value = f"{p['value']:14.6g}" if p["known"] else f"{'not excited':>14}"
        lines.append(f"{p['name']:<10}{value}{p['std']:12.3g}{p['scenario']:14.6g}{p['excitation']:12.3g}")
    lines.append("(task frame T1 about its origin p_1: m kg, m c kg m, I kg m^2; excitation = prior sigma / "
                 "posterior sigma)")
    if rep["projected"]:
        lines.append("the least-squares estimate was not physically consistent: projected onto the consistent set")
    return "\n".join(lines)


def plot_estimates(result: IdentifyResult, path: Path) -> None:
    """Each parameter's estimate and its 2-sigma band over time, the scenario's value as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 2, figsize=(10, 11), sharex=True)
    theta, std = result.estimates[:, :N_PARAMETERS], result.estimates[:, N_PARAMETERS:2 * N_PARAMETERS]
    units = ["kg"] + ["kg m"] * 3 + ["kg m$^2$"] * 6
    for i, ax in enumerate(axes.T.ravel()):
        ax.plot(result.times, theta[:, i], label="estimate")
        ax.fill_between(result.times, theta[:, i] - 2 * std[:, i], theta[:, i] + 2 * std[:, i], alpha=0.3,
                        label="$\\pm 2\\sigma$")
        ax.axhline(result.truth[i], color="k", ls="--", lw=1, label="scenario")
        span = max(abs(result.truth[i]), 5 * float(std[-1, i]), 1e-3)
        ax.set_ylim(result.truth[i] - 2 * span, result.truth[i] + 2 * span)
        ax.set_ylabel(f"{PARAMETER_NAMES[i]} ({units[i]})")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("identified object parameters (task frame T1, about p_1)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def identify_main(scenario_name, out=None, overwrite: bool = False, excitation: ExcitationConfig | None = None) -> int:
    """`dualarm identify`: run, print, write identified.json, object.yaml and identified.png to `out`."""
    from dualarm_drake.app.run import prepare_out_dir

    scenario = load_scenario(scenario_name)
    out_dir = prepare_out_dir(out or f"results/identify_{scenario.name}", overwrite)
    result = run_identification(scenario, excitation)
    rep = report(result)
    print(format_report(rep))
    (out_dir / "identified.json").write_text(json.dumps(rep, indent=2) + "\n")
    plot_estimates(result, out_dir / "identified.png")
    if rep["inertia"]["value"] is None:
        print("the excitation did not tell every parameter (see 'not excited' above): no station.object block "
              f"written; {out_dir / 'identified.json'} holds what is known")
        return 1
    block = station_object_yaml(rep)
    (out_dir / "object.yaml").write_text(block)
    print("\n# paste into a scenario:\n" + block)
    print(f"wrote {out_dir / 'identified.json'}, {out_dir / 'object.yaml'}, {out_dir / 'identified.png'}")
    return 0

"""The simulation part of a pattern: its joint trajectory walked in MuJoCo, and the verdict.

``pattern.extras["simulation"]`` (JSON-ready, written by ``Pattern.to_json``) holds, at the
pattern's samples up to the end or to the fall:

    verdict ("walked" | "drifted" | "fell", engine.simulation.verdict), walked (= verdict ==
    "walked"), fall_time [s], fall_reason, drift_reason,
    placement_errors: per footstep stood on, {index, side, sample (touch-down), position [m],
    yaw [rad] (largest errors of the sole against its footstep over the stance), slip [m],
    yaw_slip [rad] (largest slide and turn of the sole since its touch-down)},
    placement_error_max [m], placement_yaw_error_max [rad], yaw_slip_max [rad],
    yaw_moment_ratio_max [-]: the measured ground moment about the vertical through the measured CoP
    over the touching sole's friction capacity for it (engine.wholebody.yaw_moment), largest over
    the samples where one sole alone touches (the cone is exact there): at most 1 (the ground cannot give more than its friction; near 1, a sole is about
    to turn), so it also checks the capacity formula against MuJoCo's contacts (null when at some
    sample the touching sole cannot carry the measured wrench at all),
    final_drift: {position [m], yaw [rad]} of the final base against the planned one,
    cop [[x, y]] measured CoP [m] (null where no foot touches), q [[...]] simulated
    configurations in pinocchio order (free flyer x, y, z, qx, qy, qz, qw first),
    cop_error_max, cop_error_rms: |cop - zmp_reference| over those samples [m],
    final_base, final_base_planned: [x, y, yaw] of the base at the last simulated sample [m, rad],
    base_drift: |final_base - final_base_planned| in x, y [m] (= final_drift.position),
    slip_max [m], tilt_max [rad], height_drop_max [m], tracking_error_max [rad],
    torque_saturation [-], timestep [s], feedforward, sim_seconds (computer time) [s],
    simulated_seconds [s], real_time_factor [-] (simulated / computer time).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from engine.errors import ParameterError
from engine.pattern import Pattern
from engine.simulation.run import SimulationOptions, SimulationResult, simulate


def simulation_part(result: SimulationResult, pattern: Pattern, options: SimulationOptions) -> dict:
    """The JSON-ready ``simulation`` part of ``pattern`` from a simulation of its joints."""
    m = result.q.shape[0]
    err = np.linalg.norm(result.cop - pattern.zmp_reference[:m], axis=1)
    err = err[np.isfinite(err)]
    f = result.following
    return {
        "verdict": result.verdict,
        "walked": result.walked,
        "fall_time": result.fall_time,
        "fall_reason": result.fall_reason,
        "drift_reason": result.drift_reason,
        "placement_errors": [p.to_dict() for p in f.placements],
        "placement_error_max": f.placement_error_max,
        "placement_yaw_error_max": f.placement_yaw_error_max,
        "yaw_slip_max": result.yaw_slip_max,
        "yaw_moment_ratio_max": result.yaw_moment_ratio_max if math.isfinite(result.yaw_moment_ratio_max) else None,
        "final_drift": {"position": f.final_drift, "yaw": f.final_yaw_drift},
        "samples": m,
        "cop": [[None if not math.isfinite(v) else float(v) for v in row] for row in result.cop],
        "cop_error_max": float(err.max()) if err.size else None,
        "cop_error_rms": float(np.sqrt(np.mean(err**2))) if err.size else None,
        "final_base": f.final_base.tolist(),
        "final_base_planned": f.final_base_planned.tolist(),
        "base_drift": f.final_drift,
        "slip_max": result.slip_max,
        "tilt_max": result.tilt_max,
        "height_drop_max": result.height_drop_max,
        "tracking_error_max": result.tracking_error_max,
        "torque_saturation": result.torque_saturation,
        "timestep": options.timestep,
        "feedforward": options.feedforward,
        "sim_seconds": result.wall_seconds,
        "simulated_seconds": result.simulated_seconds,
        "real_time_factor": result.simulated_seconds / result.wall_seconds if result.wall_seconds > 0.0 else None,
        "q": result.q.tolist(),
    }


def add_simulation(
    pattern: Pattern,
    robot,
    options: SimulationOptions | None = None,
    progress=None,
    cache_dir: Path | None = None,
) -> Pattern:
    """The pattern with its ``simulation`` part (module docstring) and summary metrics.

    ``cache_dir``: the folder of meshes converted for MuJoCo (engine.simulation.meshes).

    Raises:
        ParameterError: a pattern without joints (generate it with include "joints"), or one
            made for another robot.
    """
    options = options or SimulationOptions()
    if pattern.joints is None:
        raise ParameterError("the simulation needs the pattern's joint trajectory (include 'joints')", field="include")
    if pattern.robot != robot.name:
        raise ParameterError(f"the pattern is for robot {pattern.robot!r}, not {robot.name!r}", field="robot")
    result = simulate(
        robot,
        pattern.joints.q,
        pattern.sampling_period,
        options,
        footsteps=pattern.footsteps,
        progress=progress,
        cache_dir=cache_dir,
    )
    part = simulation_part(result, pattern, options)
    metrics = dict(pattern.metrics)
    metrics["simulation_verdict"] = part["verdict"]
    metrics["simulation_walked"] = part["walked"]
    metrics["simulation_placement_error_max"] = part["placement_error_max"]
    metrics["simulation_yaw_slip_max"] = part["yaw_slip_max"]
    metrics["simulation_cop_error_max"] = part["cop_error_max"]
    metrics["simulation_cop_error_rms"] = part["cop_error_rms"]
    metrics["simulation_base_drift"] = part["base_drift"]
    metrics["simulation_seconds"] = part["sim_seconds"]
    return replace(pattern, extras={**pattern.extras, "simulation": part}, metrics=metrics)

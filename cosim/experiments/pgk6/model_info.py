"""What ``cosim model info`` reports about a 6-PGK parameter set: masses, geometry and the figures at the home pose."""

from __future__ import annotations

import numpy as np

__all__ = ["robot_info", "robot_info_lines"]


def robot_info(robot) -> dict:
    """Parameters and home-pose figures of ``robot`` as JSON-ready types: q_home (m), cond(J), the static
    motor forces that hold the platform at home (N), its potential energy (J) and any workspace violation."""
    p = robot.params
    home = p.home_pose
    zero = np.zeros(6)
    _, V = robot.energy(home, zero)
    return {
        "name": p.name,
        "source": p.source,
        "description": p.description,
        "total_mass_kg": p.total_mass,
        "slider_masses_kg": p.slider_masses.tolist(),
        "rod_masses_kg": p.rod_masses.tolist(),
        "rail_angles_deg": np.degrees(p.rail_angles).round(6).tolist(),
        "stroke_m": p.stroke.tolist(),
        "home_pose": home.tolist(),
        "q_home_m": robot.ik(home).tolist(),
        "cond_J_home": robot.condition(home),
        "static_motor_forces_home_N": robot.inverse_dynamics(home, zero, zero).tolist(),
        "potential_energy_home_J": V,
        "workspace_violations_home": robot.workspace_violations(home),
    }


def robot_info_lines(robot, info: dict) -> list[str]:
    """:func:`robot_info` as text, one figure per line."""
    p = robot.params
    lines = [f"robot {p.name!r}  ({p.source})"]
    if p.description:
        lines.append(f"  {p.description}")
    bad = info["workspace_violations_home"]
    lines += [
        f"  M = m0 + mp = {p.platform_mass:g} + {p.payload_mass:g} kg;  sliders {p.slider_masses.tolist()} kg",
        f"  rail angles lambda_i = {np.degrees(p.rail_angles).round(3).tolist()} deg",
        f"  stroke = {p.stroke.tolist()} m;  home pose = {info['home_pose']}",
        f"  q_home = {np.round(info['q_home_m'], 6).tolist()} m",
        f"  cond(J) at home = {info['cond_J_home']:.4g} (bound {p.max_condition:g})",
        f"  static motor forces at home = {np.round(info['static_motor_forces_home_N'], 4).tolist()} N",
        "  home pose is inside the workspace" if not bad else f"  home pose violates: {bad[0]}",
    ]
    return lines

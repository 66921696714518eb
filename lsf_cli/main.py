"""The `lsf` command-line interface (Click)."""

from __future__ import annotations

import json
import math

import click

from robot.dof import all_configs
from robot.model import HEAD, HUMANOID


class UsageError(click.UsageError):
    """Bad input: one line naming the problem and the fix; exit code 2."""


@click.group()
def cli() -> None:
    """lsf: Learning Strategy fusion on a simulated ODE humanoid."""


@cli.group()
def robot() -> None:
    """The humanoid model."""


def robot_facts() -> dict:
    """The model's figures, as a user would check them against the paper."""
    from robot.sim import Simulator

    sim = Simulator()
    sim.reset("standing")
    head = sim.bodies[HEAD]
    z_top = head.getPosition()[2] + 0.5 * HUMANOID.links[HEAD].size[2]
    m = HUMANOID
    return {
        "total_mass_kg": sum(b.getMass().mass for b in sim.bodies),
        "head_top_height_m": z_top,
        "torque_limit_Nm": m.pd.tau_max,
        "pd_gains": {"kp": m.pd.kp, "kd": m.pd.kd},
        "time_step_s": m.time_step,
        "control_step_s": m.control_step,
        "n_bodies": len(m.links),
        "joints": [
            {
                "name": j.name,
                "axis": list(j.axis),
                "lo": -math.pi if j.lo is None else j.lo,
                "hi": math.pi if j.hi is None else j.hi,
                "limited": j.lo is not None,
            }
            for j in m.joints
        ],
        "dof_configs": [
            {"name": c.name, "d": c.d, "state_dim": c.state_dim, "C_U": c.C_U.tolist()}
            for c in all_configs()
        ],
    }


@robot.command("info")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def robot_info(as_json: bool) -> None:
    """Print the humanoid's figures (mass, height, torque limit, joints, DoF configurations)."""
    facts = robot_facts()
    if as_json:
        click.echo(json.dumps(facts, indent=2))
        return
    click.echo(f"total mass       {facts['total_mass_kg']:.4f} kg")
    click.echo(f"head top (stand) {facts['head_top_height_m']:.5f} m")
    click.echo(f"torque limit     {facts['torque_limit_Nm']:.3f} Nm  (PD kp 2.5, kd 0.08)")
    click.echo(f"physics step     {facts['time_step_s'] * 1e3:.1f} ms; control step 5 ms")
    click.echo(f"{len(facts['joints'])} hinges:")
    for i, j in enumerate(facts["joints"]):
        lim = f"[{j['lo']:+.3f}, {j['hi']:+.3f}]" if j["limited"] else "unlimited"
        axis = "xyz"[j["axis"].index(1.0)]
        click.echo(f"  J{i:<2} {j['name']:<18} axis {axis}  {lim}")
    click.echo("DoF configurations: " + ", ".join(c["name"] for c in facts["dof_configs"]))


def main() -> None:
    cli()


if __name__ == "__main__":
    main()

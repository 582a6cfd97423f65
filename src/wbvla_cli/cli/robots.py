"""`wbvla robots`: the registered robots, their joint groups and masses."""

from __future__ import annotations

from typing import Annotated

import typer

from wbvla_cli.cli import common as c


def _describe(spec) -> dict:
    from wbvla_cli.robots.model import compile_robot

    m = compile_robot(spec)
    return {
        "name": spec.name,
        "description": spec.description,
        "source": spec.source,
        "mass_kg": round(float(m.body_subtreemass[m.body(spec.pelvis).id]), 3),
        "groups": {g: list(getattr(spec, g)) for g in ("legs", "waist", "arms", "grippers")},
        "locked_joints": list(spec.locked_joints),
        "timestep": spec.timestep,
        "head_camera": {"name": spec.head_camera.name, "fovy_deg": spec.head_camera.fovy_deg},
    }


def robots(
    robot: Annotated[str | None, typer.Argument(help="A robot name or spec YAML to describe.")] = None,
    json: c.Json = False,
) -> None:
    from rich.console import Console
    from rich.table import Table

    from wbvla_cli.robots import g1, registry

    if robot is not None:
        rows = [_describe(registry.get(robot))]
    else:
        rows = []
        for n in registry.names():
            if n == "g1" and not g1.available():
                rows.append({"name": "g1", "description": "not installed: pip install 'wbvla[g1]'"})
                continue
            rows.append(_describe(registry.get(n)))
    if json:
        c.emit_json({"robots": rows})
        return
    t = Table(title="wbvla robots")
    for col in ("name", "DoF (legs/waist/arms/grippers)", "mass (kg)", "description"):
        t.add_column(col)
    for r in rows:
        g = r.get("groups")
        dof = "/".join(str(len(g[k])) for k in ("legs", "waist", "arms", "grippers")) if g else "-"
        t.add_row(r["name"], dof, str(r.get("mass_kg", "-")), r["description"])
    Console().print(t)

"""Write a run-time variant of a controller's export: the same weights, other run-time settings in its sidecar.

    python examples/sidecar_variant.py x2-lmo runs/sidecars/x2-lmo-course --preset course
    python examples/sidecar_variant.py x2-lmo OUT --course-keeping '{"start_m": 0, "stop_m": 0.03,
        "start_rad": 0.1, "stop_rad": 0.03, "engage_s": 1.0}' --sweep-scale 0.7 0.7 1.0
    wbvla eval-sim --metric accuracy --policy x2-lmo --policy runs/sidecars/x2-lmo-course --trials 10

SRC is a shipped name (x2-lmo, x2-velocity) or an export directory (policy.json beside policy.onnx and
policy.pt). ``--course-keeping`` sets ``command_space.course_keeping`` (lmo/runtime.py CourseKeeper),
``--station-keeping`` updates ``command_space.station_keeping`` key by key (``'{}'``: none), ``--sweep-scale``
multiplies the stepping reference's trained sweep (``gait_clock.sweep_rad``; the trained value is kept as
``sweep_rad_trained``). ``--preset course`` is the course-keeping variant measured in docs/model_card_x2.md
("Course keeping"): the heading of a walk held within 0.1 rad once the command has been held 1 s, and on the
discrete controller the sweep at 0.7 of the trained one; ``--preset course-late`` the same heading with the
sweep at 0.7 only once the keeper is engaged (``engaged_sweep``); ``--preset off`` (or ``--course-keeping
'{}'``) no course keeping. ``--station-anchor stop`` re-anchors an observed station offset where the robot is
when a command drops (lmo/runtime.py StationOffset; "reference", as trained, is the default); ``--run-time``
writes what examples/ship_reference_policy.py writes into a shipped sidecar (the recovery latch's baseline and
release, station keeping), so that a run's export is measured as it would ship. The variant is checked by
loading it as the runtime does; what was changed is recorded in its training.json under ``variant``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

# the heading of a walk held within 0.1 rad once a command has been held 1 s (docs/model_card_x2.md)
HEADING = {"start_m": 0.0, "stop_m": 0.03, "start_rad": 0.1, "stop_rad": 0.03, "engage_s": 1.0}
PRESETS = {
    "course": {
        "discrete": {"course_keeping": HEADING, "sweep_scale": [0.7, 0.7, 1.0]},
        "velocity": {"course_keeping": {**HEADING, "gain": 4.0}},
    },
    # the same heading, and the sweep at 0.7 only once the keeper is engaged: short steps keep the trained gait
    # (x2-lmo's shipped setting since December 22)
    "course-late": {
        "discrete": {"course_keeping": {**HEADING, "engaged_sweep": [0.7, 0.7, 1.0]}},
        "velocity": {"course_keeping": {**HEADING, "gain": 4.0}},
    },
    # no course keeping: the sidecar as it was trained (Table 4's rows)
    "off": {"discrete": {"course_keeping": {}}, "velocity": {"course_keeping": {}}},
}


def fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(2)


def json_arg(text: str | None, what: str) -> dict | None:
    if text is None:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        fail(f"{what}: not JSON ({e.msg})")
    if not isinstance(value, dict):
        fail(f"{what}: a JSON object, e.g. '{{\"start_rad\": 0.1}}'")
    return value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src")
    ap.add_argument("dst", type=Path)
    ap.add_argument("--preset", choices=sorted(PRESETS))
    ap.add_argument("--course-keeping")
    ap.add_argument("--station-keeping")
    ap.add_argument("--sweep-scale", type=float, nargs=3, metavar=("X", "Y", "YAW"))
    ap.add_argument("--station-anchor", choices=["reference", "stop"])
    ap.add_argument("--run-time", action="store_true")
    args = ap.parse_args()

    from wbvla_cli import reference_controllers
    from wbvla_cli.errors import ConfigError

    src = reference_controllers.path(args.src) or Path(args.src)
    if not (src / "policy.json").is_file():
        fail(f"{args.src}: neither a shipped controller ({', '.join(reference_controllers.available())}) nor an "
             "export directory with a policy.json")  # fmt: skip
    if args.dst.exists():
        fail(f"{args.dst} exists: pick a new directory")
    meta = json.loads((src / "policy.json").read_text())
    mode = meta["command_space"]["mode"]
    change: dict = dict(PRESETS[args.preset].get(mode, {})) if args.preset else {}
    if (ck := json_arg(args.course_keeping, "--course-keeping")) is not None:
        change["course_keeping"] = ck
    if (sk := json_arg(args.station_keeping, "--station-keeping")) is not None:
        change["station_keeping"] = sk
    if args.sweep_scale:
        if min(args.sweep_scale) < 0:
            fail(f"--sweep-scale {' '.join(f'{x:g}' for x in args.sweep_scale)}: factors of 0 or more")
        change["sweep_scale"] = list(args.sweep_scale)
    if args.station_anchor:
        change["station_anchor"] = args.station_anchor
    if args.run_time:
        from ship_reference_policy import apply_run_time

        if not (rec := apply_run_time(meta)):
            fail(f"{args.src}: no recovery latch in its stepping reference to set")
        change["run_time"] = rec
    if not change:
        fail("nothing to change: give --preset, --course-keeping, --station-keeping, --sweep-scale, "
             "--station-anchor or --run-time")  # fmt: skip

    if "course_keeping" in change:  # an empty one: none
        if change["course_keeping"]:
            meta["command_space"]["course_keeping"] = dict(change["course_keeping"])
        else:
            meta["command_space"].pop("course_keeping", None)
    if "station_keeping" in change:  # key by key; an empty one: none
        if change["station_keeping"]:
            meta["command_space"]["station_keeping"] = {**meta["command_space"].get("station_keeping", {}),
                                                        **change["station_keeping"]}  # fmt: skip
        else:
            meta["command_space"].pop("station_keeping", None)
    if "sweep_scale" in change:
        clock = next((f for f in meta["observation"]["frame"] if f["name"] == "gait_clock"), None)
        if clock is None or not any(clock.get("sweep_rad", [])):
            fail(f"{args.src}: no stepping reference sweep to scale")
        trained = list(clock.get("sweep_rad_trained", clock["sweep_rad"]))
        clock["sweep_rad_trained"] = trained
        clock["sweep_rad"] = [
            round(a * float(f), 6) for a, f in zip(trained, change["sweep_scale"], strict=True)
        ]

    if "station_anchor" in change:
        block = next((b for b in meta["observation"].get("extra", []) if b["name"] == "station_offset"), None)
        if block is None:
            fail(f"{args.src}: no observed station offset to re-anchor")
        block["anchor"] = change["station_anchor"]

    tmp = args.dst.with_name(args.dst.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("__pycache__"))
    (tmp / "policy.json").write_text(json.dumps(meta, indent=2) + "\n")
    rec_path = tmp / "training.json"
    rec = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    rec["variant"] = {"of": args.src, **change}
    rec_path.write_text(json.dumps(rec, indent=2) + "\n")
    try:  # loaded as the runtime loads it: a bad setting is a one-line error and no directory
        from wbvla_cli.lmo.export import ExportedPolicy
        from wbvla_cli.lmo.runtime import PolicyRunner
        from wbvla_cli.robots import registry

        pol = ExportedPolicy(tmp)
        PolicyRunner(pol, registry.get(meta["robot"]), 1)
    except (ConfigError, ValueError, TypeError) as e:  # a missing key, a limit out of order, a non-number
        shutil.rmtree(tmp)
        fail(str(e) if isinstance(e, ConfigError) else f"{args.src}: a setting is not a number ({e})")
    tmp.rename(args.dst)
    print(json.dumps({"variant": str(args.dst), **change}))


if __name__ == "__main__":
    main()

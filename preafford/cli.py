"""The ``preafford`` command line: one entry point, subcommands per job."""

from __future__ import annotations

import json
from typing import Annotated

import typer

app = typer.Typer(
    help="PreAfford: affordance-based pre-grasping in SAPIEN 3, and its explorer.",
    no_args_is_help=True,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks; each prints one JSON object.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


@app.command()
def info() -> None:
    """List the scenes and object categories with the train/test split."""
    from preafford.geometry import CATEGORIES, SCENES, SPLITS, make_object
    from preafford.geometry import categories as _  # noqa: F401 - registers generators

    typer.echo("scenes: " + ", ".join(SCENES))
    for kind, split in SPLITS.items():
        for part, names in split.items():
            typer.echo(f"{kind}/{part}: " + ", ".join(names))
    typer.echo("")
    for name in sorted(CATEGORIES):
        o = make_object(name, 0)
        ext = " x ".join(f"{v:.3f}" for v in o.extents)
        typer.echo(f"  {name:<11} hard={o.hard!s:<5} seed 0: {ext} m, {o.mass:.3f} kg")


@bench_app.command("sim")
def bench_sim_cmd(
    repeats: Annotated[int, typer.Option(help="Timed repeats per measurement.")] = 20,
    category: Annotated[str, typer.Option(help="Object category.")] = "tablet",
    scene: Annotated[str, typer.Option(help="Scene name.")] = "edge",
) -> None:
    """Median seconds of a push, a grasp, a scene build and a 4096-point observation."""
    from preafford.bench import bench_sim

    typer.echo(json.dumps(bench_sim(repeats=repeats, category=category, scene_name=scene)))


def main() -> None:
    app()


if __name__ == "__main__":
    main()

"""The `symrl-robot` command line (typer), assembled from app/commands/. User errors end in
one line and a non-zero exit."""

from __future__ import annotations

import sys

import typer
from rich.markup import escape
from rich.table import Table
from typer.exceptions import TyperException

from app.commands import cell, evaluate, experiments, production, review, sigma, train
from app.commands.common import USER_ERRORS, out
from app.domains.methods import DEFAULT_METHOD, METHODS
from app.domains.tasks import TASKS

cli = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help text is plain: "[colour]" stays as written
    help="On-robot learning of pick + support policies (C4-equivariant DQN).",
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"symrl-robot {version('symrl-robot')}")
        raise typer.Exit()


@cli.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="print the version and exit"
    ),
) -> None:
    """On-robot learning of pick + support policies (C4-equivariant DQN)."""


@cli.command()
def tasks() -> None:
    """List the tasks and their policies (paper Tables II-IV)."""
    table = Table("task", "sigma", "beta", "main policy", "picks", "supporting policy")
    for t in TASKS.values():
        table.add_row(
            t.name,
            f"{t.sigma:.2f}",
            "-" if t.beta is None else f"{t.beta:.2f}",
            t.main.describe(),
            str(t.main_steps),
            t.support.describe(),
        )
    out.print(table)
    for t in TASKS.values():
        out.print(
            f"[bold]{t.name}[/]: {escape(t.summary)} (at most {t.max_support_episodes} "
            "supporting episodes, then the main policy picks; caps: "
            f"{t.main_steps} picks, {t.support_steps} supporting steps)"
        )
    methods = Table("method (train --method)", "Table V", "policies", "networks")
    for m in METHODS.values():
        methods.add_row(
            m.name + (" (default)" if m.name == DEFAULT_METHOD else ""),
            m.label,
            f"{m.main_label} main frozen + supporting" if m.support else "main alone",
            "C4-equivariant" if m.equivariant else "plain, 8x augmented",
        )
    out.print(methods)
    for m in METHODS.values():
        out.print(f"[bold]{m.name}[/]: {escape(m.summary)}")


cli.command()(train.train)
cli.command("eval")(evaluate.evaluate_cmd)
cli.command("run")(production.run_cmd)
cli.command("calibrate-sigma")(sigma.calibrate_sigma)
cli.command()(review.review)
cli.command()(experiments.sweep)
cli.command()(experiments.report)
cli.command()(cell.check)
cli.add_typer(cell.calibrate, name="calibrate")


def main(argv: list[str] | None = None) -> int:
    """Entry point: user errors become one line on stderr and exit code 1 (usage: 2)."""
    try:
        rv = cli(args=argv, standalone_mode=False, prog_name="symrl-robot")
    except TyperException as exc:  # bad command line: typer's usage errors
        if exc.format_message():  # (empty when typer has just printed the help)
            print(f"error: {exc.format_message()}", file=sys.stderr)
        return exc.exit_code
    except USER_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except typer.Exit as exc:
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("interrupted", file=sys.stderr)
        return 130
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())

"""The ``pearl`` command: one sub-command per DVC stage."""

from __future__ import annotations

import typer

from stages.evaluate import evaluate
from stages.ipl import ipl
from stages.labels import labels
from stages.policy import policy
from stages.profile import profile
from stages.report import report
from stages.reward import reward
from stages.source import source
from stages.study import study_app
from stages.task_similarity import task_similarity
from stages.target import target
from stages.validate import validate

app = typer.Typer(
    help="PEARL pipeline stages (run through `dvc repro`; each reads params.yaml).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _start() -> None:
    # every command first removes what killed writers left in data/ and reports/, also leftovers of a
    # stage that DVC later restored from its run cache without running it (pipeline.atomic)
    from pipeline.atomic import sweep_leftovers

    sweep_leftovers("data", "reports")


app.command()(validate)
app.command()(source)
app.command()(target)
app.command()(labels)
app.command()(profile)
app.command()(reward)
app.command()(policy)
app.command()(ipl)
app.command()(evaluate)
app.command()(report)
app.command()(task_similarity)
app.add_typer(study_app, name="study")

if __name__ == "__main__":
    app()

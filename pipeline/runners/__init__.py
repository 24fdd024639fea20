"""Stage runners: one module per DVC stage, each ``run(cfg, paths) -> summary``.

A runner does a stage's IO and orchestration: it reads the input stores and files named by its
``paths`` (a small frozen dataclass of the stage's inputs, outputs and options), calls the
algorithms (arrays in, arrays out) and writes the outputs atomically. It returns the summary line
that ``stages/<stage>.py``, the command-line parser, echoes. This file imports nothing, so one
stage's closure never drags in another's code.
"""

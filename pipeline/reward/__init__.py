"""Reward learning from preferences: PT, RPT, PT+Semi, batched seeds, relabelling and metrics.

The ``reward@<run>`` stage's IO (stores in, checkpoints and the relabelled store out) is
pipeline/runners/reward.py; here, arrays in and arrays out. This file imports nothing, so that the
validate stage, the report and the studies read the kinds (:mod:`pipeline.reward.registry`) without torch.
"""

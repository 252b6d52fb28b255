"""The paper's experiments (Jiang, Wu, Sui, Processes 2025, §5) and their reproduction.

``experiments`` (every setting, given or chosen, and one run), ``execution`` (the runs on
the sweep engine of :mod:`aprmpc.campaign.engine`, resumable), ``queries`` (a run of the
results), ``tables``, ``verdicts`` (the paper's claims checked), ``render`` (markdown, CSV,
the generated blocks of docs/REPRODUCTION.md), ``figures``, ``outputs`` (the files).
``aprmpc reproduce`` runs them.
"""

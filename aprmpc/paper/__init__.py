"""The paper's experiments (Jiang, Wu, Sui, Processes 2025, §5): settings, runs, tables."""

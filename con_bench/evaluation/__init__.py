"""The evaluator and what it writes: ``con-bench evaluate`` (workers, isolation, journal, resume) in
``evaluator``, results files, the scorer, tables and plots, forced forgetting (a protocol option), single
rollouts and play mode."""

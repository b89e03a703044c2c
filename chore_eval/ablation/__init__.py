"""The paper's ablation end to end: rows a–g, the baselines, Tables 1 and 2 (``chore-eval --ablation``).

- :mod:`.rows`: what each row and baseline runs;
- :mod:`.checkpoints`: the three network checkpoints, where they are found, their recorded recipes;
- :mod:`.neural`: row a, the neural reconstruction scored with row g's alignment;
- :mod:`.runner`: the resumable stages, from the dataset to the reports.

The tables themselves are :mod:`chore_eval.evaluation.ablation`.
"""

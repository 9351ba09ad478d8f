"""What every method's boxes are measured in and trained against, below the networks.

- :mod:`.frame` - the normalised camera frame of a view (``reference_frame``, ``normalise``,
  ``denormalise``), in which every network predicts corners and the set loss compares them;
- :mod:`.symmetry` - the corner orders that describe the same box;
- :mod:`.matcher` - Hungarian (and, for dense outputs, by-location) matching of predictions
  to ground-truth boxes;
- :mod:`.losses` - the set loss (``SetCriterion``, ``targets_from_batch``).

The networks (``model/``, ``baselines/``) and the trainer import these alike; nothing here
imports either of them, the dataset, or the trainer.
"""

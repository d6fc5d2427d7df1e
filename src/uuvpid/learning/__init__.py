"""Learning: black-box optimisers (``optim``) and the training loop (``train``) (docs/tuning.md,
docs/training_and_evaluation.md §2-§3). Submodules are imported on demand."""

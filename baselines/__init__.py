"""The re-implemented baselines; importing the package registers them."""

from baselines import drgrl, leap, rig, ris  # noqa: F401  (registers dr-grl, leap, rig, ris)

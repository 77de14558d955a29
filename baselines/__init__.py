"""The re-implemented baselines; importing the package registers them."""

from baselines import drgrl, leap, rig, ris, td3_her  # noqa: F401  (registers dr-grl, leap, rig, ris, td3-her)

"""Golden rollouts per simulator version; ``python -m tests.golden.regenerate`` rewrites them."""

"""Developer tools: benchmarks, the network-namespace harness (``tools.netns``) and scripts.

Not part of the installed package; run from a checkout (``python tools/NAME.py``).
"""

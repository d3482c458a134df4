"""Research probes: questions asked while building leapbot-lite, outside the library.

Each module is run with ``python -m experiments.<name>`` from the repository root; see
experiments/README.md. ``leapbot_lite`` never imports this package.
"""

"""Everything that compares with a simulator's truth: the paper's tables, the de-Mura demo, the
scores of a luminance map against its truth and the exact footprints of a rig.

Production modules never import this package (nor :mod:`panelrectify.simulate`); the command line,
the benchmarks and the tests do.
"""

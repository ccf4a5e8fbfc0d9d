"""Plants the mutant named by $PANELRECTIFY_MUTANT in every Python process (see bench/mutants.py).

Only on ``PYTHONPATH`` during ``bench/mutants.py`` runs; does nothing without the variable.
"""

import os
import sys

if os.environ.get("PANELRECTIFY_MUTANT"):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    import mutants

    mutants.plant(os.environ["PANELRECTIFY_MUTANT"])

import os
import sys
from pathlib import Path

from hypothesis import settings

# Let the tests import their helpers (reference.py, strategies.py) by module name.
sys.path.insert(0, str(Path(__file__).resolve().parent))

# Property tests draw the same examples on every run (derandomized, no example database), so a
# suite that passed once passes again on any machine. HYPOTHESIS_PROFILE=explore searches afresh.
settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

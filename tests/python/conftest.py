import sys
from pathlib import Path

# Let the tests import their helpers (reference.py, strategies.py) by module name.
sys.path.insert(0, str(Path(__file__).resolve().parent))

"""Type checks shared by the config validators (`train`, `trpo`, `bc`, `runner`, `reproduce`)."""

import numpy as np


def is_int(value) -> bool:
    """True for a Python or numpy integer; False for bool (an int subclass that is never a count)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_count(value) -> bool:
    """True for an integer >= 1 (`is_int`)."""
    return is_int(value) and value >= 1

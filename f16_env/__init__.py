"""F16Lateral: a Gymnasium environment of the F-16 lateral/directional dynamics."""
from f16_env.model import THETA_NAMES, THETA_TRUE  # noqa: F401

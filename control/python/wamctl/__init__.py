"""Python binding of the compiled WAM controller core (control/)."""
from ._wamctl import *  # noqa: F401,F403

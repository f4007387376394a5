"""One line describing the machine a benchmark ran on, for the reports' headers."""

from __future__ import annotations

import os
import platform

__all__ = ["machine_line"]


def machine_line(*, load: bool = False) -> str:
    """Processor, logical CPUs and Python version; with ``load``, the load average now too.

    Parameters
    ----------
    load : bool
        Append the 1, 5 and 15 minute load averages (where the OS reports them).

    Examples
    --------
    >>> "logical CPUs, Python" in machine_line()
    True
    """
    line = f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}"
    if load and hasattr(os, "getloadavg"):
        one, five, fifteen = os.getloadavg()
        line += f", load average at report time {one:.2f}/{five:.2f}/{fifteen:.2f}"
    return line

"""Number formatting of the report tables and progress lines."""

from __future__ import annotations


def fmt_num(v: float | None, unit: str = "", digits: int = 3) -> str:
    """``v`` with ``digits`` decimals and an optional unit; ``-`` for None."""
    if v is None:
        return "-"
    return f"{v:.{digits}f}" + (f" {unit}" if unit else "")


def fmt_pct(v: float | None) -> str:
    """A signed percentage (``+1.2 %``; tiny non-zero values keep one significant digit)."""
    if v is None:
        return "-"
    if 0 < abs(v) < 0.05:  # do not print a real, tiny difference as "+0.0 %"
        return f"{v:+.1g} %"
    return f"{v:+.1f} %"


def fmt_p(v: float | None) -> str:
    """A p-value: two significant digits, scientific below 1e-4; ``-`` for None."""
    if v is None:
        return "-"
    return f"{v:.2g}" if v >= 1e-4 else f"{v:.1e}"


def fmt_ci(lo: float | None, hi: float | None, digits: int = 3, unit: str = "") -> str:
    """A confidence interval ``[lo, hi]`` with an optional unit; ``-`` if either end is None."""
    if lo is None or hi is None:
        return "-"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]" + (f" {unit}" if unit else "")


def rel_diff(ours: float | None, paper: float | None) -> float | None:
    """Relative difference of ours from the paper's value [%] (None if either is missing or 0)."""
    if ours is None or paper is None or paper == 0:
        return None
    return 100.0 * (ours - paper) / abs(paper)

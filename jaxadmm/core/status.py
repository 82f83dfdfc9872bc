"""Outcome codes shared by every solver (iLQR, augmented Lagrangian, ADMM, joint, rounds);
`loop.py` sets them."""

import enum


class Status(enum.IntEnum):
    """Why a solve stopped. Only CONVERGED is a success."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    LINE_SEARCH_FAILED = 2
    NONFINITE = 3
    RUNNING = 4  # internal: the loop (`loop.py`) has not stopped yet

    @property
    def label(self) -> str:
        return {
            0: "converged",
            1: "iteration cap",
            2: "line-search failure",
            3: "non-finite",
            4: "running",
        }[int(self)]


def describe(code) -> str:
    """Human-readable name of a status code (an int or a 0-d array)."""
    return Status(int(code)).label

"""The one status vocabulary of every pccjax result.

Every result type reports how it ended with a member of :class:`Status`:

====================  =====================  ==========================================
result                field                  statuses
====================  =====================  ==========================================
:class:`BoxResult`    ``status``             ``FOUND``, ``NO_CANDIDATE``
:class:`GrowResult`   ``status``             ``FOUND``, ``ANCHOR_INFEASIBLE``
:class:`Certificate`  ``status``             ``CERTIFIED``, ``NOT_CERTIFIED``
:class:`IKResult`     ``status`` (int array) ``REACHED``, ``NOT_REACHED``, ``NONFINITE``
``FitStatus``         ``status``             ``CONVERGED``, ``NOT_CONVERGED``, ``NONFINITE``
:class:`Verification` ``status``             ``PROVEN``, ``VIOLATED``, ``UNDECIDED``
====================  =====================  ==========================================

A member is a ``str`` (its value, e.g. ``"found"``, compares equal to the string and
is written as it to JSON) with a stable integer :attr:`Status.code` and a one-line
:attr:`Status.message`. Results computed inside ``jit``/``vmap`` (``IKResult``) hold
the integer codes in an array, since strings cannot live in one;
``Status.of(code)`` turns a code back into the member.
"""

from __future__ import annotations

import enum

import numpy as np


class Status(str, enum.Enum):
    """How a pccjax computation ended (see the module docstring for which result
    reports which)."""

    # the first three codes are the IK codes stored in arrays: keep them 0, 1, 2
    REACHED = "reached"
    NOT_REACHED = "not reached"
    NONFINITE = "non-finite"
    FOUND = "found"
    NO_CANDIDATE = "no candidate passed"
    ANCHOR_INFEASIBLE = "anchor infeasible"
    CERTIFIED = "certified"
    NOT_CERTIFIED = "not certified"
    CONVERGED = "converged"
    NOT_CONVERGED = "not converged"
    PROVEN = "proven"
    VIOLATED = "violated"
    UNDECIDED = "undecided"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @property
    def code(self) -> int:
        """Stable integer code (what array-valued results store)."""
        return _CODES[self]

    @property
    def message(self) -> str:
        """One line saying what the status means."""
        return _MESSAGES[self]

    @property
    def ok(self) -> bool:
        """Whether the computation delivered what was asked for."""
        return self in _OK

    @classmethod
    def of(cls, code) -> "Status":
        """The member with integer ``code`` (a Python int or a 0-d array)."""
        return _BY_CODE[int(np.asarray(code))]


_CODES = {s: i for i, s in enumerate(Status)}
_BY_CODE = {i: s for s, i in _CODES.items()}
_OK = frozenset({Status.REACHED, Status.FOUND, Status.CERTIFIED, Status.CONVERGED, Status.PROVEN})
_MESSAGES = {
    Status.REACHED: "reached: tip error <= tol",
    Status.NOT_REACHED: "not reached: returned the closest point found inside the box "
                        "(target unreachable from this start or outside h(box))",
    Status.NONFINITE: "non-finite values",
    Status.FOUND: "a box passed every check",
    Status.NO_CANDIDATE: "no candidate box passed the checks",
    Status.ANCHOR_INFEASIBLE: "no feasible anchor configuration to grow a box from",
    Status.CERTIFIED: "every evaluated point of the box is feasible, within the limits, "
                      "away from the singular angles, and the targets are met",
    Status.NOT_CERTIFIED: "the certification found a violation (see the certificate's fields)",
    Status.CONVERGED: "converged: the gradient or the step fell below its tolerance",
    Status.NOT_CONVERGED: "not converged: the step budget ran out",
    Status.PROVEN: "proven: interval enclosures show every configuration of the box feasible and "
                   "every target reached by some configuration of it",
    Status.VIOLATED: "violated: a configuration of the box violates a margin (the counterexample)",
    Status.UNDECIDED: "undecided: the budget ran out before every sub-box was proven",
}

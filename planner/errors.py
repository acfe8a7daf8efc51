"""The planner's one failure kind: a well-formed scene it cannot plan, which becomes a fallback plan.

``PlanningError`` covers what can happen while planning valid input: no lane runs in the ego's
direction, the QP solver fails or returns non-finite numbers. Bad input is a ``ValueError`` and
anything else is a bug; both propagate (docs/design.md, "Two kinds of failure").
"""


class PlanningError(Exception):
    """This step cannot be planned; ``Planner.plan`` falls back (or, with ``strict=True``, raises it).

    :param reason: what went wrong, for the fallback plan's status
    :param solution: the solver's answer when the QP failed (its time and iterations are reported)
    """

    def __init__(self, reason: str, solution=None):
        super().__init__(reason)
        self.solution = solution

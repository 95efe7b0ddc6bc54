"""The evaluation's one error type (its own module: every evaluation module raises it)."""


class EvaluationError(ValueError):
    """Bad evaluation input; the message is one line naming the key, value or problem."""

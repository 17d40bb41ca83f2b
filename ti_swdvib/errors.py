"""Errors that reach the user as one line (the CLI turns them into exit status 2)."""


class InputError(ValueError):
    """Bad user input: the message names the field and what is allowed, on one line."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class MeshError(InputError):
    """A mesh that cannot be used as given."""

    def __init__(self, message: str, field: str = "mesh"):
        super().__init__(field, message)


class InstabilityError(RuntimeError):
    """The state became non-finite; the message names the step, the first bad entity and dt."""

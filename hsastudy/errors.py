"""The one exception root. The CLI maps every `HsaStudyError` to a red message and exit code 2."""


class HsaStudyError(Exception):
    """A user-facing error: bad input, a refused operation, an infeasible request."""


class ProtocolError(HsaStudyError):
    """A protocol file that cannot be used. `issues` holds one line per broken rule."""

    def __init__(self, source: str, issues: list[str]):
        self.source = source
        self.issues = list(issues)
        super().__init__("\n".join(f"{source}: {issue}" for issue in self.issues))

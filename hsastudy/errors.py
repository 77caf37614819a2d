"""The one exception root. The CLI maps every `HsaStudyError` to a red message and exit code 2."""


class HsaStudyError(Exception):
    """A user-facing error: bad input, a refused operation, an infeasible request.

    remedy: the name of the library parameter that would let the operation go ahead (for
    example "again", "force", "replace", "allow_remote"); the CLI turns it into its flag.
    """

    def __init__(self, message: str, remedy: str | None = None):
        super().__init__(message)
        self.remedy = remedy


class ProtocolError(HsaStudyError):
    """A protocol file that cannot be used. `issues` holds one line per broken rule."""

    def __init__(self, source: str, issues: list[str]):
        self.source = source
        self.issues = list(issues)
        super().__init__("\n".join(f"{source}: {issue}" for issue in self.issues))

"""The one error type that bad input produces.

Every reader, writer and command of the project reports a corrupt, truncated or
inconsistent input (or an unusable output location) by raising :class:`BTFError`,
which names the file and the problem.  Command-line tools print its message and
exit with status 2 instead of showing a traceback.

Example
-------
>>> err = BTFError("sample.btf", "bad signature")
>>> str(err)
'sample.btf: bad signature'
>>> import pickle; str(pickle.loads(pickle.dumps(err)))
'sample.btf: bad signature'
"""

from __future__ import annotations

import os

__all__ = ["BTFError"]


class BTFError(ValueError):
    """A BTF (or compressed BTF) file is unusable.

    Parameters
    ----------
    path : str or os.PathLike or None
        The file the problem was found in (``None`` for in-memory data).
    problem : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)

    def __reduce__(self):
        # picklable (an error raised in another process -- a pwt-batch worker -- reaches
        # the client as itself), with any attributes set on it (``detail``)
        return (type(self), (self.path, self.problem), dict(self.__dict__))

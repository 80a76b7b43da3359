"""The one root of every error a user can cause (a bad file, field, option or geometry).

It lives in the lowest layer so that the data loaders, the model, the planner and the command
line all raise subclasses of it; the command line turns any of them into one line
``aclplan: error: ...`` and exit status 2.
"""


class AclplanError(ValueError):
    """Something the user can fix: the message names the file, field or option."""

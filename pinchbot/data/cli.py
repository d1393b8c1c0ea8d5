"""Sub-commands of this part (filled in by its issue)."""


def register(sub) -> None:
    pass

"""``pinchbot demo``: the end-to-end main job."""


def register(sub) -> None:
    pass

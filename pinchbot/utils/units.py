"""Lengths the commands take in centimetres (``--goals 8,10``, ``--heights-cm 6.5``), parsed in one place.

Every command-line length is in cm; inside the package every length is in metres (``pinchbot.frames``).
A value below 1 cm is no length of this task and almost always a value in metres typed by mistake, so
it is refused instead of silently making a 0.06 cm cylinder.
"""

from __future__ import annotations


def numbers(text: str, flag: str) -> list[float]:
    """``"7,9.5"`` -> ``[7.0, 9.5]``; a one-line error naming ``flag`` for anything else."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers in cm, got {text!r}") from None
    if not values:
        raise ValueError(f"{flag} must name at least one number in cm, got {text!r}")
    return values


def cm_to_m(values_cm: list[float], flag: str) -> list[float]:
    """Centimetres -> metres (to the micrometre); values below 1 cm are refused as metres."""
    small = [v for v in values_cm if v < 1.0]
    if small:
        raise ValueError(
            f"{flag} {','.join(f'{v:g}' for v in values_cm)}: lengths are in cm and {small[0]:g} would be "
            "under 1 cm; values like that look like metres"
        )
    return [round(v / 100.0, 6) for v in values_cm]


def cm_list_to_m(text: str | None, flag: str) -> list[float] | None:
    """``"5.5,7"`` (cm) -> ``[0.055, 0.07]`` (m); None when the flag was not given."""
    return None if text is None else cm_to_m(numbers(text, flag), flag)

"""The words a clinician reads for the code's names: segments, joints and angles.

The code names (config.SEGMENTS, config.JOINTS, pedalling.ANGLES) stay inside; the dashboard's
clinician-facing tabs and the report show these ("left thigh", "left knee", "left knee flexion"). A name that
comes back from a browser's dropdown is mapped back with `code_name`, which accepts only the
names shown.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from legcap.config import JOINTS, SEGMENTS


def spoken(code: str) -> str:
    """A code name in words: "knee_flexion_left" → "left knee flexion", "thigh_right" → "right
    thigh"; a name without a side has its underscores turned into spaces."""
    words = code.split("_")
    if words[-1] in ("left", "right"):
        words = [words[-1], *words[:-1]]
    return " ".join(words)


#: Display name per code name, for every segment, joint and joint angle the dashboard shows.
SEGMENT_NAMES: dict[str, str] = {s: spoken(s) for s in SEGMENTS}
JOINT_NAMES: dict[str, str] = {j: spoken(j) for j in JOINTS}
ANGLE_NAMES: dict[str, str] = {
    a: spoken(a).replace("abduction", "ab/adduction")
    for a in (
        "knee_flexion_left", "knee_flexion_right", "hip_flexion_left", "hip_flexion_right",
        "hip_abduction_left", "hip_abduction_right",
    )
}  # fmt: skip


def display_names(codes: Iterable[str], names: Mapping[str, str]) -> tuple[str, ...]:
    """The display names of `codes`, in their order."""
    return tuple(names[c] for c in codes)


def in_words(text: str) -> str:
    """`text` (a status line, a message) with every segment's code name in words."""
    for code, words in SEGMENT_NAMES.items():
        text = text.replace(code, words)
    return text


def code_name(shown: object, names: Mapping[str, str]) -> str | None:
    """The code name whose display name is `shown` (a browser's value), None for anything else."""
    if not isinstance(shown, str):
        return None
    return next((code for code, name in names.items() if name == shown), None)

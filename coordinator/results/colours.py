"""The colours of the arms, the same in the ``curves`` figures and on the report page.

Twelve colours that stay apart on white, also for the common forms of colour blindness as far
as twelve can: the first eight are Okabe and Ito's palette (Color Universal Design, 2008, with
black moved to the end), then four dark tones chosen to differ from all of them in lightness.
No two of them are shades of one hue, so Table 1's neighbours (``bidi_ens_td1``, ``stepwise``,
``trajwise_kalman``) no longer share a green. The last four are also drawn dashed, a second
cue beside the colour; beyond twelve arms the colours repeat with the dashing swapped
(:func:`style_of`).
"""

from __future__ import annotations

PALETTE = (
    "#0072b2",  # blue
    "#e69f00",  # orange
    "#009e73",  # bluish green
    "#cc79a7",  # reddish purple (before vermilion: a study of 4 arms gets 4 distinct hues)
    "#d55e00",  # vermilion
    "#56b4e9",  # sky blue
    "#b8a000",  # dark yellow (Okabe-Ito's yellow darkened to show on white)
    "#7f7f7f",  # grey
    "#000000",  # black
    "#6a3d9a",  # dark purple
    "#8c510a",  # brown
    "#01665e",  # dark teal
)


def style_of(index: int) -> tuple[str, bool]:
    """(colour, dashed) of the ``index``-th arm drawn."""
    position = index % len(PALETTE)
    return PALETTE[position], (position >= 8) != ((index // len(PALETTE)) % 2 == 1)

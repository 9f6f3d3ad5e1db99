"""Pictures of a replay: a GIF (one frame per step), a PNG strip of frames, or an SVG.

Frame t (0..100) shows the state at the start of step t: the 10 x 10 grid, the POIs (green
squares, numbered by slot), the four rovers (coloured discs, numbered 0-3) with their last 8
cells as a trail, and a thin line from each rover to the cell its current target type points
at, labelled ``>P`` (the POI it senses) or ``>R1``-``>R3`` (its 1st-3rd ranked rover): the
labels name targets, the numbers in the discs name rovers. A capture is a star on the captured
cell for :data:`STAR_FRAMES` frames, with a dashed line to the cell where that POI slot
respawned (method §1.4: a captured POI reappears at a fresh random cell). The caption counts
the captures so far; the episode's G appears only on its last frame. Every frame carries the
legend at its foot, so a GIF explains itself outside the page.
The GIF and PNG are drawn with Pillow (matplotlib's own dependency); the SVG is plain text.
"""

from __future__ import annotations

from pathlib import Path

from bfc.coordinator.results.episode import N_STEPS, Episode

CELL = 40
MARGIN = 10
HEADER = 44
FOOTER = 50
SIZE = 10 * CELL + 2 * MARGIN
COLOURS = ["#d62728", "#1f77b4", "#ff7f0e", "#9467bd"]
POI_COLOUR = "#2ca02c"
TRAIL = 8
#: frames a capture's star stays visible (at 120 ms a frame, about 0.7 s)
STAR_FRAMES = 6
TARGET_NAMES = [">P", ">R1", ">R2", ">R3"]
LEGEND = ("squares: POIs, by slot; discs: rovers 0-3, with their trails",
          "star: a capture; dashed line: where the captured POI respawned",
          ">P, >R1-R3: a rover's target: the POI it senses, its 1st-3rd ranked rover")
_OFFSETS = [(-7, -7), (7, -7), (-7, 7), (7, 7)]  # rovers sharing a cell stay visible


def _centre(cell, rover: int | None = None) -> tuple[float, float]:
    x = MARGIN + cell[1] * CELL + CELL / 2
    y = HEADER + MARGIN + cell[0] * CELL + CELL / 2
    if rover is not None:
        x, y = x + _OFFSETS[rover][0], y + _OFFSETS[rover][1]
    return x, y


def frame_caption(episode: Episode, t: int) -> str:
    """``step t/100   captured so far n``, and the episode's G on the last frame only."""
    so_far = sum(episode.rewards[:t])
    caption = f"step {t}/{N_STEPS}   captured so far {so_far}"
    return caption + (f"   G = {episode.score}" if t >= N_STEPS else "")


def recent_captures(episode: Episode, t: int) -> list[tuple[int, tuple, tuple, int]]:
    """(slot, captured cell, the cell the slot respawned at, age in frames) of the captures
    at the end of steps t - STAR_FRAMES .. t - 1, newest last."""
    found = []
    for step in range(max(0, t - STAR_FRAMES), t):
        for slot, cell in episode.captures[step]:
            found.append((slot, cell, episode.pois[step + 1][slot], t - 1 - step))
    return found


def _star(x: float, y: float, r: float) -> list[tuple[float, float]]:
    import math

    points = []
    for k in range(10):
        radius = r if k % 2 == 0 else r * 0.45
        angle = -math.pi / 2 + k * math.pi / 5
        points.append((x + radius * math.cos(angle), y + radius * math.sin(angle)))
    return points


def _fonts():
    from PIL import ImageFont

    try:  # Pillow's own scalable font (with FreeType); else its small bitmap font
        return ImageFont.load_default(size=14), ImageFont.load_default(size=12)
    except (TypeError, OSError):
        return ImageFont.load_default(), ImageFont.load_default()


def _dashed(draw, start: tuple[float, float], end: tuple[float, float], colour: str) -> None:
    length = max(abs(end[0] - start[0]), abs(end[1] - start[1]), 1.0)
    pieces = max(1, int(length // 6))
    for k in range(0, pieces, 2):
        a, b = k / pieces, min(k + 1, pieces) / pieces
        draw.line([(start[0] + a * (end[0] - start[0]), start[1] + a * (end[1] - start[1])),
                   (start[0] + b * (end[0] - start[0]), start[1] + b * (end[1] - start[1]))],
                  fill=colour, width=1)


def draw_frame(episode: Episode, t: int, title: str = ""):
    """Frame t as a Pillow image."""
    from PIL import Image, ImageDraw

    big, small = _fonts()
    image = Image.new("RGB", (SIZE, SIZE + HEADER + FOOTER), "white")
    draw = ImageDraw.Draw(image)
    width = SIZE - 2 * MARGIN  # a long title (a default replay's says why): smaller, then cut
    font = big if draw.textlength(title, font=big) <= width else small
    words = title.split(" ")
    while len(words) > 1 and draw.textlength(" ".join(words), font=font) > width:
        words = words[:-2] + ["..."] if words[-1] == "..." else words[:-1] + ["..."]
    draw.text((MARGIN, 4), " ".join(words)[:90], fill="black", font=font)
    draw.text((MARGIN, 23), frame_caption(episode, t), fill="#333333", font=big)
    for k in range(11):
        offset = MARGIN + k * CELL
        draw.line([(offset, HEADER + MARGIN), (offset, HEADER + MARGIN + 10 * CELL)],
                  fill="#cccccc")
        draw.line([(MARGIN, HEADER + offset), (MARGIN + 10 * CELL, HEADER + offset)],
                  fill="#cccccc")
    for _slot, captured, respawned, age in recent_captures(episode, t):
        x, y = _centre(captured)
        _dashed(draw, (x, y), _centre(respawned), POI_COLOUR)
        radius = 19 - 2 * age
        draw.polygon(_star(x, y, radius), fill="#ffd700", outline="#b8860b")
    for slot, poi in enumerate(episode.pois[t]):
        x, y = _centre(poi)
        draw.rectangle([x - 13, y - 13, x + 13, y + 13], fill="#c7e9c0", outline=POI_COLOUR,
                       width=2)
        draw.text((x - 4, y - 8), str(slot), fill=POI_COLOUR, font=small)
    for rover in range(4):
        trail = [_centre(episode.rovers[s][rover], rover) for s in range(max(0, t - TRAIL), t + 1)]
        if len(trail) > 1:
            draw.line(trail, fill=COLOURS[rover], width=2)
        if t < N_STEPS:
            x, y = _centre(episode.rovers[t][rover], rover)
            ax, ay = _centre(episode.aims[t][rover])
            draw.line([(x, y), (ax, ay)], fill=COLOURS[rover], width=1)
            draw.text((x + 8, y - 18), TARGET_NAMES[episode.targets[t][rover]],
                      fill=COLOURS[rover], font=small)
        x, y = trail[-1]
        draw.ellipse([x - 7, y - 7, x + 7, y + 7], fill=COLOURS[rover], outline="black")
        draw.text((x - 3, y - 7), str(rover), fill="white", font=small)
    for line, text in enumerate(LEGEND):
        draw.text((MARGIN, SIZE + HEADER + 2 + 15 * line), text, fill="#555555", font=small)
    return image


def write_gif(episode: Episode, path: Path, title: str = "", milliseconds: int = 120) -> None:
    frames = [draw_frame(episode, t, title) for t in range(N_STEPS + 1)]
    durations = [milliseconds] * N_STEPS + [1500]  # linger on the last frame
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=durations, loop=0,
                   optimize=True)


def write_png_strip(episode: Episode, path: Path, title: str = "", count: int = 6) -> None:
    """``count`` frames, evenly spaced from step 0 to step 100, in rows of 3."""
    from PIL import Image

    steps = [round(k * N_STEPS / (count - 1)) for k in range(count)]
    columns = min(count, 3)
    rows = -(-count // columns)
    height = SIZE + HEADER + FOOTER
    strip = Image.new("RGB", (SIZE * columns, height * rows), "white")
    for index, t in enumerate(steps):
        frame = draw_frame(episode, t, title if index == 0 else "")
        strip.paste(frame, ((index % columns) * SIZE, (index // columns) * height))
    strip.save(path, format="PNG")


def svg_text(episode: Episode, title: str = "") -> str:
    """The whole episode in one SVG: full trails, every capture (star, step number), the POIs
    and rovers where the episode ended."""
    from html import escape

    height = SIZE + HEADER
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{SIZE}" height="{height}" '
             f'viewBox="0 0 {SIZE} {height}" font-family="sans-serif" font-size="12">',
             f'<rect width="{SIZE}" height="{height}" fill="white"/>',
             f'<text x="{MARGIN}" y="18">{escape(title)}</text>',
             f'<text x="{MARGIN}" y="36" fill="#333">100 steps, G = {episode.score}; '
             'stars: captures (step)</text>']
    for k in range(11):
        offset = MARGIN + k * CELL
        parts.append(f'<line x1="{offset}" y1="{HEADER + MARGIN}" x2="{offset}" '
                     f'y2="{HEADER + MARGIN + 10 * CELL}" stroke="#ccc"/>')
        parts.append(f'<line x1="{MARGIN}" y1="{HEADER + offset}" x2="{MARGIN + 10 * CELL}" '
                     f'y2="{HEADER + offset}" stroke="#ccc"/>')
    for rover in range(4):
        points = " ".join(f"{x:.0f},{y:.0f}" for x, y in
                          (_centre(step[rover], rover) for step in episode.rovers))
        parts.append(f'<polyline points="{points}" fill="none" stroke="{COLOURS[rover]}" '
                     'stroke-width="1.5" stroke-opacity="0.5"/>')
    for t, captured in enumerate(episode.captures):
        for _, cell in captured:
            x, y = _centre(cell)
            star = " ".join(f"{a:.1f},{b:.1f}" for a, b in _star(x, y, 15))
            parts.append(f'<polygon points="{star}" fill="#ffd700" fill-opacity="0.7" '
                         f'stroke="#b8860b"><title>step {t}</title></polygon>')
    for slot, poi in enumerate(episode.pois[-1]):
        x, y = _centre(poi)
        parts.append(f'<rect x="{x - 13}" y="{y - 13}" width="26" height="26" fill="#c7e9c0" '
                     f'stroke="{POI_COLOUR}" stroke-width="2"/><text x="{x - 3}" y="{y + 4}" '
                     f'fill="{POI_COLOUR}">{slot}</text>')
    for rover in range(4):
        x, y = _centre(episode.rovers[-1][rover], rover)
        parts.append(f'<circle cx="{x}" cy="{y}" r="7" fill="{COLOURS[rover]}" stroke="black">'
                     f'<title>rover {rover}</title></circle>')
    parts.append("</svg>")
    return "\n".join(parts)


def write(episode: Episode, path: Path, title: str = "") -> None:
    """By the file's suffix: .gif, .png (a strip of frames) or .svg."""
    suffix = path.suffix.lower()
    if suffix == ".gif":
        write_gif(episode, path, title)
    elif suffix == ".png":
        write_png_strip(episode, path, title)
    elif suffix == ".svg":
        path.write_text(svg_text(episode, title))
    else:
        raise ValueError(f"cannot write {path.suffix!r}: use .gif, .png, .svg or .json")

"""Pictures of a PBMaze state: a text grid (``ansi``) and an image (``rgb_array``).

Both rooms are drawn side by side, the sender's on the left, separated by the wall between them
(the sender's right end and the receiver's left end face it), as in the paper's figure. The image
colours the goal's exit green and the other exit pink; :func:`legend_entries` says what every
colour means, for a legend next to the images.
"""

from __future__ import annotations

import numpy as np

from sb3_ctd.maze.config import ROWS
from sb3_ctd.maze.core import GOAL_NAMES, GOAL_UP, Maze, MazeState

# cell kinds
_WALL, _FLOOR, _BOOTH, _DECOY, _RBOOTH, _EXIT_UP, _EXIT_DOWN = range(7)
_GLYPHS = {_WALL: "#", _FLOOR: ".", _BOOTH: "B", _DECOY: "d", _RBOOTH: "b", _EXIT_UP: "^", _EXIT_DOWN: "v"}
_COLOURS = {
    _WALL: (60, 60, 60),
    _FLOOR: (235, 235, 235),
    _BOOTH: (240, 150, 40),
    _DECOY: (160, 160, 200),
    _RBOOTH: (240, 150, 40),
}
_CORRECT_EXIT_COLOUR = (90, 190, 90)
_WRONG_EXIT_COLOUR = (235, 160, 175)
_SENDER_COLOUR = (40, 80, 220)
_RECEIVER_COLOUR = (220, 40, 40)
_COSTLY_COLOUR = (155, 48, 208)  # purple, as the paper marks costly booths

RGB = tuple[int, int, int]


def _kinds(maze: Maze) -> np.ndarray:
    """Cell kinds of the picture: sender room, one wall column, receiver room."""
    cfg = maze.config
    ls, lr = cfg.sender_length, cfg.receiver_length
    grid = np.full((ROWS, ls + 1 + lr + 1), _WALL)
    grid[:, :ls][maze.sender_floor] = _FLOOR
    grid[:, :ls][maze.sender_booth_mask] = _DECOY
    for b in cfg.booths:
        grid[b.position[1], b.position[0]] = _BOOTH
    right = grid[:, ls + 1 :]
    right[maze.receiver_floor] = _FLOOR
    right[cfg.receiver_booth[1], cfg.receiver_booth[0]] = _RBOOTH
    right[0, lr], right[2, lr] = _EXIT_UP, _EXIT_DOWN
    return grid


def _positions(maze: Maze, state: MazeState) -> tuple[tuple[int, int], tuple[int, int]]:
    sx, sy = maze.sender_xy(int(state.sender))
    rx, ry = maze.receiver_xy(int(state.receiver))
    return (sx, sy), (maze.config.sender_length + 1 + rx, ry)


def render_ansi(maze: Maze, state: MazeState) -> str:
    """Text grid: ``S``/``R`` agents, ``B`` functional booth, ``d`` decoy, ``b`` receiver's booth,
    ``^``/``v`` exits, ``#`` wall; a status line with goal, token and step."""
    grid = [[_GLYPHS[k] for k in row] for row in _kinds(maze)]
    (sx, sy), (rx, ry) = _positions(maze, state)
    grid[sy][sx] = "S"
    grid[ry][rx] = "R"
    lines = ["".join(row) for row in grid]
    lines.append(f"goal={GOAL_NAMES[int(state.goal)]} token={int(state.token):+d} t={int(state.t)}")
    return "\n".join(lines) + "\n"


def legend_entries(maze: Maze) -> list[tuple[str, str, RGB]]:
    """What the colours of :func:`render_rgb_array` mean: ``(label, kind, rgb)`` with ``kind``
    ``"disc"`` (an agent), ``"cell"`` (a filled cell) or ``"outline"``; only what the maze has."""
    cfg = maze.config
    entries = [
        ("sender", "disc", _SENDER_COLOUR),
        ("receiver", "disc", _RECEIVER_COLOUR),
        ("phone booth (sender's / receiver's)", "cell", _COLOURS[_BOOTH]),
    ]
    if any(b.cost > 0 for b in cfg.booths):
        entries.append(("costly booth", "outline", _COSTLY_COLOUR))
    if cfg.n_decoys:
        entries.append(("decoy booth (does nothing)", "cell", _COLOURS[_DECOY]))
    return entries + [
        ("exit of the goal (correct)", "cell", _CORRECT_EXIT_COLOUR),
        ("other exit (wrong)", "cell", _WRONG_EXIT_COLOUR),
        ("wall", "cell", _COLOURS[_WALL]),
    ]


def render_rgb_array(maze: Maze, state: MazeState, cell_px: int = 24) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 image; costly booths are outlined in purple, the agents are discs
    (sender blue, receiver red; booths orange so that an agent on a booth stays visible), the
    goal's exit is green and the other one pink (see :func:`legend_entries`)."""
    kinds = _kinds(maze)
    correct, wrong = (_EXIT_UP, _EXIT_DOWN) if int(state.goal) == GOAL_UP else (_EXIT_DOWN, _EXIT_UP)
    colours = {**_COLOURS, correct: _CORRECT_EXIT_COLOUR, wrong: _WRONG_EXIT_COLOUR}
    palette = np.array([colours[k] for k in range(len(colours))], dtype=np.uint8)
    img = np.repeat(np.repeat(palette[kinds], cell_px, axis=0), cell_px, axis=1)
    img[::cell_px, :] = 120  # grid lines
    img[:, ::cell_px] = 120
    for b in maze.config.booths:
        if b.cost > 0:
            x, y = b.position
            block = img[y * cell_px : (y + 1) * cell_px, x * cell_px : (x + 1) * cell_px]
            block[:3], block[-3:], block[:, :3], block[:, -3:] = (_COSTLY_COLOUR,) * 4
    yy, xx = np.mgrid[:cell_px, :cell_px]
    disc = (yy - cell_px / 2 + 0.5) ** 2 + (xx - cell_px / 2 + 0.5) ** 2 <= (cell_px * 0.35) ** 2
    for (x, y), colour in zip(_positions(maze, state), (_SENDER_COLOUR, _RECEIVER_COLOUR)):
        img[y * cell_px : (y + 1) * cell_px, x * cell_px : (x + 1) * cell_px][disc] = colour
    return img

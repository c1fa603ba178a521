"""Pictures of env states as RGB arrays (``uint8 [H, W, 3]``), drawn with NumPy alone.

The Gymnasium wrappers' ``rgb_array`` renders and ``dtguided render``'s animations draw with
the same functions, so an animation's frame is the env's own render of that state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dtguided.envs.maze import MOVES

CARTPOLE_SIZE = (200, 300)
MAZE_CELL = 24
_EXIT, _AGENT, _PATH = (60, 180, 75), (30, 90, 200), (170, 200, 240)


def cartpole_picture(x: float, theta: float) -> np.ndarray:
    """The cart at position ``x`` on the track, its pole at angle ``theta`` (radians)."""
    height, width = CARTPOLE_SIZE
    frame = np.full((height, width, 3), 255, dtype=np.uint8)
    frame[150:152] = 0  # the track
    cx = round(150 + x / 2.4 * 140)
    frame[140:150, max(cx - 15, 0) : min(cx + 15, width)] = (40, 40, 40)
    for t in np.linspace(0, 1, 200):
        px = round(cx + t * 100 * np.sin(theta))
        py = round(140 - t * 100 * np.cos(theta))
        if 0 <= px < width and 0 <= py < height:
            frame[max(py - 1, 0) : py + 2, max(px - 1, 0) : px + 2] = (200, 120, 60)
    return frame


def maze_picture(
    openings: np.ndarray, size: int, agent: tuple[int, int], path: Sequence[tuple[int, int]] = ()
) -> np.ndarray:
    """The ``size`` x ``size`` maze with its walls (from ``openings[y, x, action]``), the exit
    (green), the cells of ``path`` (light blue: where the agent has been) and the agent."""
    c, m = MAZE_CELL, size
    frame = np.full((m * c + 1, m * c + 1, 3), 255, dtype=np.uint8)
    for x, y in path:
        frame[y * c + 2 : y * c + c - 1, x * c + 2 : x * c + c - 1] = _PATH
    frame[(m - 1) * c + 3 : m * c - 2, (m - 1) * c + 3 : m * c - 2] = _EXIT
    ax, ay = agent
    frame[ay * c + 6 : ay * c + c - 5, ax * c + 6 : ax * c + c - 5] = _AGENT
    for y in range(m):
        for x in range(m):
            for a, (dx, dy) in enumerate(MOVES):
                if openings[y, x, a]:
                    continue
                if dx == 0:  # a wall on the north or south side
                    row = y * c if dy < 0 else (y + 1) * c
                    frame[row, x * c : (x + 1) * c + 1] = 0
                else:
                    col = x * c if dx < 0 else (x + 1) * c
                    frame[y * c : (y + 1) * c + 1, col] = 0
    return frame


DOORKEY_CELL = 16
_WALL, _KEY, _LOCKED, _DOOR_OPEN = (90, 90, 90), (230, 190, 30), (200, 60, 60), (240, 200, 200)


def doorkey_picture(
    size: int,
    walls: np.ndarray,
    agent: tuple[int, int],
    direction: tuple[int, int],
    key: tuple[int, int] | None,
    door: tuple[int, int],
    door_open: bool,
    goal: tuple[int, int],
) -> np.ndarray:
    """DoorKey's grid (``walls[y, x]``), the goal (green), the key (yellow, where it lies),
    the door (red while shut, pale when open) and the agent (blue, a dot on the side it faces)."""
    c = DOORKEY_CELL
    frame = np.full((size * c, size * c, 3), 255, dtype=np.uint8)

    def fill(cell: tuple[int, int], colour, inset: int = 1) -> None:
        x, y = cell
        frame[y * c + inset : (y + 1) * c - inset, x * c + inset : (x + 1) * c - inset] = colour

    for y, x in zip(*np.nonzero(walls), strict=True):
        fill((int(x), int(y)), _WALL, 0)
    fill(goal, _EXIT)
    fill(door, _DOOR_OPEN if door_open else _LOCKED)
    if key is not None:
        fill(key, _KEY, 5)
    fill(agent, _AGENT, 3)
    x, y = agent
    dx, dy = direction
    cx, cy = x * c + c // 2 + dx * (c // 2 - 4), y * c + c // 2 + dy * (c // 2 - 4)
    frame[cy - 1 : cy + 2, cx - 1 : cx + 2] = 255
    return frame

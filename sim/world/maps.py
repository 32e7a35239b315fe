"""Grid maps for the path-following experiment (the paper's Sec. 4.3 and Fig. 9).

A map is a small text file::

    ; comment lines start with ';' (a '#' is an obstacle cell)
    cell 1.0
    ##########
    #S.......#
    #..###...#
    #..###..T#
    ##########

The first non-comment line is the header ``cell SIZE`` (the cell edge in metres, > 0). Every
following non-comment line is one row of the grid, all of the same width, top row first:

- ``#`` obstacle, ``.`` free;
- ``S`` / ``T``: the start and target of the main path (exactly one each);
- ``s`` / ``t``: an optional second pair, S1 and T1 (both or neither).

Coordinates: cell ``(i, j)`` is column ``i`` from the left and row ``j`` from the *bottom*.
World coordinates (metres) put the origin at the centre of the ``S`` cell, so cell ``(i, j)``
is centred at ``((i - iS) * cell, (j - jS) * cell)`` and the main path starts at the paper's
"grid (0, 0)". Everything outside the grid counts as an obstacle; a map needs no ``#`` cell at
all (the planner keeps the robot's body inside the edge, see :func:`penps_sim.world.planner.plan`).

Malformed files raise :class:`MapError` whose message is ``file:line:col: message``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from penps_sim.shipped import shipped_path

#: The characters a grid row may contain, and what they mean.
CELL_CHARS = {
    "#": "obstacle",
    ".": "free",
    "S": "start S",
    "T": "target T",
    "s": "start S1",
    "t": "target T1",
}
_MARK_NAMES = {"S": "S", "T": "T", "s": "S1", "t": "T1"}


class MapError(ValueError):
    """A malformed map file; ``str(err)`` is ``file:line:col: message`` (``file: message``
    when the file itself cannot be read)."""

    def __init__(self, file: str, line: int, col: int, message: str):
        self.file = file
        self.line = line
        self.col = col
        self.message = message
        where = f"{file}:{line}:{col}" if line > 0 else file
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class GridMap:
    """An occupancy grid with named marks.

    ``occupied[j, i]`` is True for an obstacle at column ``i``, row ``j`` counted from the
    bottom. ``marks`` maps ``"S"``, ``"T"`` and optionally ``"S1"``, ``"T1"`` to ``(i, j)``.
    """

    occupied: np.ndarray
    cell: float
    marks: dict[str, tuple[int, int]] = field(default_factory=dict)
    name: str = "map"
    #: The file the map came from (for error messages), and each mark's ``(line, col)`` there.
    source: str = ""
    mark_places: dict[str, tuple[int, int]] = field(default_factory=dict)

    def where(self, mark: str | None = None) -> str:
        """``file:line:col`` of ``mark`` (or just the file) for error messages."""
        src = self.source or f"{self.name}.map"
        if mark is not None and mark in self.mark_places:
            line, col = self.mark_places[mark]
            return f"{src}:{line}:{col}"
        return src

    @property
    def width(self) -> int:
        """Number of columns."""
        return int(self.occupied.shape[1])

    @property
    def height(self) -> int:
        """Number of rows."""
        return int(self.occupied.shape[0])

    def inside(self, i: int, j: int) -> bool:
        """True if the cell ``(i, j)`` lies on the grid."""
        return 0 <= i < self.width and 0 <= j < self.height

    def is_free(self, i: int, j: int) -> bool:
        """True if ``(i, j)`` is on the grid and not an obstacle."""
        return self.inside(i, j) and not bool(self.occupied[j, i])

    @property
    def origin(self) -> tuple[int, int]:
        """The cell at the world origin (the ``S`` mark)."""
        return self.marks.get("S", (0, 0))

    def to_world(self, i: float, j: float) -> tuple[float, float]:
        """Centre of cell ``(i, j)`` in metres."""
        i0, j0 = self.origin
        return ((float(i) - i0) * self.cell, (float(j) - j0) * self.cell)

    def to_cell(self, x: float, y: float) -> tuple[int, int]:
        """The cell whose square contains the point ``(x, y)`` (may lie off the grid)."""
        i0, j0 = self.origin
        return (
            int(np.floor(x / self.cell + 0.5)) + i0,
            int(np.floor(y / self.cell + 0.5)) + j0,
        )

    def pairs(self) -> list[tuple[str, str]]:
        """The start/target pairs present: ``[("S", "T")]`` and ``("S1", "T1")`` if given."""
        out = [("S", "T")]
        if "S1" in self.marks:
            out.append(("S1", "T1"))
        return out

    def obstacle_boxes(self) -> np.ndarray:
        """Obstacle squares as rows ``[xmin, ymin, xmax, ymax]`` in metres (for clearance)."""
        js, is_ = np.nonzero(self.occupied)
        h = 0.5 * self.cell
        i0, j0 = self.origin
        cx = (is_ - i0) * self.cell
        cy = (js - j0) * self.cell
        return np.stack([cx - h, cy - h, cx + h, cy + h], axis=1).astype(np.float64)

    def bounds(self) -> tuple[float, float, float, float]:
        """The map's outer edge ``(xmin, ymin, xmax, ymax)`` in metres."""
        h = 0.5 * self.cell
        x0, y0 = self.to_world(0, 0)
        x1, y1 = self.to_world(self.width - 1, self.height - 1)
        return (x0 - h, y0 - h, x1 + h, y1 + h)

    def edge_clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance from each point to the map's outer edge (0 outside the map)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        xmin, ymin, xmax, ymax = self.bounds()
        edge = np.minimum.reduce([x - xmin, xmax - x, y - ymin, ymax - y])
        return np.maximum(edge, 0.0)

    def clearance(self, x: np.ndarray, y: np.ndarray, edge: bool = True) -> np.ndarray:
        """Distance from each point to the nearest obstacle square or (with ``edge``) the
        map's outer edge; without obstacles and ``edge=False`` it is ``inf``."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        # Outside the grid is an obstacle: distance to the outer edge (0 once outside).
        best = self.edge_clearance(x, y) if edge else np.full(x.shape, np.inf)
        boxes = self.obstacle_boxes()
        if boxes.size:
            flat_x = x.reshape(-1, 1)
            flat_y = y.reshape(-1, 1)
            dx = np.maximum(np.maximum(boxes[:, 0] - flat_x, 0.0), flat_x - boxes[:, 2])
            dy = np.maximum(np.maximum(boxes[:, 1] - flat_y, 0.0), flat_y - boxes[:, 3])
            d = np.sqrt(dx * dx + dy * dy).min(axis=1).reshape(x.shape)
            best = np.minimum(best, d)
        return best


def parse_map(text: str, filename: str = "<map>") -> GridMap:
    """Parse map text (format in the module docstring); raises :class:`MapError`."""
    cell: float | None = None
    rows: list[tuple[int, str]] = []  # (line number, row text)
    last_line = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        last_line = lineno
        line = raw.rstrip()
        stripped = line.lstrip()
        if not stripped or stripped.startswith(";"):
            continue
        if cell is None:
            cell = _parse_header(line, lineno, filename)
            continue
        rows.append((lineno, line))
    if cell is None:
        raise MapError(filename, max(last_line, 1), 1, "empty map: expected a header `cell SIZE`")
    if not rows:
        raise MapError(filename, last_line, 1, "the map has a header but no grid rows")

    width = len(rows[0][1])
    grid = np.zeros((len(rows), width), dtype=bool)
    found: dict[str, tuple[int, int, int, int]] = {}  # mark -> (i, row index, line, col)
    for r, (lineno, line) in enumerate(rows):
        if len(line) != width:
            col = min(len(line), width) + 1
            raise MapError(
                filename,
                lineno,
                col,
                f"row has {len(line)} cells, expected {width} like the first row "
                f"(line {rows[0][0]})",
            )
        for c, ch in enumerate(line):
            if ch not in CELL_CHARS:
                allowed = " ".join(f"'{k}'" for k in CELL_CHARS)
                raise MapError(
                    filename, lineno, c + 1, f"unknown cell character {ch!r}; allowed: {allowed}"
                )
            if ch == "#":
                grid[r, c] = True
            elif ch in _MARK_NAMES:
                name = _MARK_NAMES[ch]
                if name in found:
                    _, _, pl, pc = found[name]
                    raise MapError(
                        filename, lineno, c + 1, f"second {name} mark (first at {pl}:{pc})"
                    )
                found[name] = (c, r, lineno, c + 1)
    nrows = len(rows)
    for need in ("S", "T"):
        if need not in found:
            raise MapError(filename, rows[0][0], 1, f"the map has no {need} mark")
    if ("S1" in found) != ("T1" in found):
        have, miss = ("S1", "T1") if "S1" in found else ("T1", "S1")
        _, _, pl, pc = found[have]
        raise MapError(filename, pl, pc, f"{have} ('s'/'t') given without {miss}")
    # Store rows bottom-up so that j grows with y.
    occupied = grid[::-1].copy()
    marks = {name: (i, nrows - 1 - r) for name, (i, r, _, _) in found.items()}
    places = {name: (line, col) for name, (_, _, line, col) in found.items()}
    return GridMap(
        occupied=occupied, cell=cell, marks=marks, name=Path(filename).stem, source=filename,
        mark_places=places,
    )  # fmt: skip


def _parse_header(line: str, lineno: int, filename: str) -> float:
    parts = line.split()
    col = len(line) - len(line.lstrip()) + 1
    if parts[0] != "cell":
        raise MapError(
            filename, lineno, col, f"expected the header `cell SIZE` (metres), found {parts[0]!r}"
        )
    if len(parts) != 2:
        raise MapError(filename, lineno, col, "the header is `cell SIZE` with one number")
    vcol = line.index(parts[1], col - 1 + 4) + 1
    try:
        cell = float(parts[1])
    except ValueError:
        raise MapError(filename, lineno, vcol, f"cell size {parts[1]!r} is not a number") from None
    if not np.isfinite(cell) or cell <= 0.0:
        raise MapError(filename, lineno, vcol, f"cell size must be positive, got {parts[1]}")
    return cell


def load_map(path: str | Path) -> GridMap:
    """Read and parse a map file; a missing file raises :class:`MapError` too."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(str(p), 0, 0, "no such map file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(str(p), 0, 0, f"cannot read map file: {exc}") from None
    return parse_map(text, str(p))


#: The folder of the shipped maps (``models/maps/``, package data ``penps_models``).
MAPS_DIR = shipped_path("maps")


def shipped_maps() -> list[Path]:
    """The map files shipped in ``models/maps/``, sorted by name."""
    return sorted(MAPS_DIR.glob("*.map"))


def resolve_map(name_or_path: str) -> Path:
    """A map given by file path, or by the stem of a shipped map (e.g. ``lane``)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix:
        return p
    cand = MAPS_DIR / f"{name_or_path}.map"
    return cand if cand.exists() else p

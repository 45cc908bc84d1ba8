"""How a command prints its tables: on a console as wide as the terminal in one (a fixed width elsewhere), split
into blocks of columns that fit it."""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console
from rich.markup import escape
from rich.table import Table


def table_console(width: int) -> Console:
    """A console for a command's tables on stdout. In a terminal it takes the terminal's width, and rich wraps
    each cell to fit: a fixed wider width left every line for the terminal to break, box drawing and all (the
    stats table came out 195 columns wide in an 80-column terminal). Piped or in a log, `width` columns, so a
    table is not squeezed into the 80 columns rich assumes where it cannot ask."""
    console = Console()
    return console if console.is_terminal else Console(width=width)


Column = tuple[str, str]  # header, justify ("left" or "right")


def print_blocks(
    console: Console, title: str, keys: Sequence[Column], columns: Sequence[Column], rows: Sequence[Sequence[str]]
) -> None:
    """A table whose rows are cells of `keys`, then of `columns`: as one table where it fits the console, else as
    several, one under the other, each with the key columns and as many of the rest as fit, in order (as pandas
    prints a wide frame). Keys and numbers (right-justified columns) are not wrapped, so a report's numbers
    stay whole on one line wherever the keys and the widest column fit side by side (every OVAL report at 80
    columns). A text column too wide for the console wraps in a block of its own. Where even the keys and one
    column do not fit, that block wraps everything: rich would otherwise cut its cells short with `…`."""

    def table(chosen: list[int], with_title: bool, wrap_all: bool = False, squeezed: bool = False) -> Table:
        """The block of `chosen` columns; `squeezed`, with each text cell (and header) cut to its longest word:
        the narrowest rich can wrap it to, where rich's own minimum would count unwrapped cells as wrapped."""
        shown = (lambda text: max(text.split(), key=len, default="")) if squeezed else (lambda text: text)
        out = Table(title=title if with_title else None)
        fold = "fold" if wrap_all else "ellipsis"  # wrapping everything, a word wider than its column folds too
        for header, justify in keys:
            out.add_column(header, justify=justify, no_wrap=not wrap_all, overflow=fold)  # type: ignore[arg-type]
        for i in chosen:  # text (left-justified) may wrap in a block of its own; numbers only where nothing fits
            header, justify = columns[i]
            text = justify != "right"
            no_wrap = not text and not wrap_all
            out.add_column(
                shown(header) if text else header,
                justify=justify,
                no_wrap=no_wrap,
                overflow=fold,  # type: ignore[arg-type]
            )
        for row in rows:
            cells = [row[len(keys) + i] if columns[i][1] == "right" else shown(row[len(keys) + i]) for i in chosen]
            out.add_row(*row[: len(keys)], *cells)
        return out

    unbounded = console.options.update_width(1_000_000)  # a measurement is capped at the width it is given

    def fits(block: list[int], squeezed: bool = False) -> bool:
        """Whether the block fits on one line a row (or, `squeezed`, with its text columns wrapped)."""
        return console.measure(table(block, False, squeezed=squeezed), options=unbounded).maximum <= console.width

    blocks: list[list[int]] = [[]]
    for i in range(len(columns)):
        if blocks[-1] and not fits([*blocks[-1], i]):
            blocks.append([])
        blocks[-1].append(i)
    if len(blocks) == 1:
        console.print(table(blocks[0], True, wrap_all=not fits(blocks[0], squeezed=True)))
        return
    console.print(f"[italic]{escape(title)}[/italic]")  # a table's own title wraps to the table's width
    for block in blocks:
        console.print(table(block, False, wrap_all=not fits(block, squeezed=True)))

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
    prints a wide frame). Keys and numbers (right-justified columns) are never wrapped, so a report's numbers
    stay whole wherever the keys and the widest column fit side by side (every OVAL report at 80 columns;
    narrower, rich shortens them with a visible `…`). A text column too wide for the console wraps in a block
    of its own."""

    def table(chosen: list[int], with_title: bool) -> Table:
        out = Table(title=title if with_title else None)
        for header, justify in keys:
            out.add_column(header, justify=justify, no_wrap=True)  # type: ignore[arg-type]
        for i in chosen:  # text (left-justified) may wrap in a block of its own; numbers never do
            header, justify = columns[i]
            out.add_column(header, justify=justify, no_wrap=justify == "right")  # type: ignore[arg-type]
        for row in rows:
            out.add_row(*row[: len(keys)], *(row[len(keys) + i] for i in chosen))
        return out

    unbounded = console.options.update_width(1_000_000)  # a measurement is capped at the width it is given

    blocks: list[list[int]] = [[]]
    for i in range(len(columns)):
        if blocks[-1] and console.measure(table([*blocks[-1], i], False), options=unbounded).maximum > console.width:
            blocks.append([])
        blocks[-1].append(i)
    if len(blocks) == 1:
        console.print(table(blocks[0], True))
        return
    console.print(f"[italic]{escape(title)}[/italic]")  # a table's own title wraps to the table's width
    for block in blocks:
        console.print(table(block, False))

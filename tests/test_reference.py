"""The generated reference docs match the models they are generated from."""

import pytest

from oval.reference import DOCS, GENERATED, render


@pytest.mark.parametrize("page", sorted(GENERATED))
def test_generated_docs_are_not_stale(page):
    assert (DOCS / page).read_text() == render(page), f"docs/{page} is stale: run `python -m oval.reference`"


def test_every_generated_block_is_present():
    for page, makers in GENERATED.items():
        text = (DOCS / page).read_text()
        for name in makers:
            assert f"<!-- generated: {name} -->" in text, (page, name)

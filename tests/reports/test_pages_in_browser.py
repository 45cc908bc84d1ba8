"""`oval report view` and a golden folder's index.html in headless Chromium, used as a reviewer uses them."""

import shutil

import duckdb
import pytest
from typer.testing import CliRunner

from oval.cli.main import app
from oval.reports.golden import load_golden
from oval.reports.golden_page import write_golden_index

from ..browser import chromium, open_page
from ..rundir.helpers import recommit

runner = CliRunner()
HOSTILE_LABEL = '<script>alert("label")</script> chair'
HOSTILE_REASON = '"><img src=x onerror=alert(1)> the point is on the wall'


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


@pytest.fixture(scope="module")
def view(demo_run, tmp_path_factory):
    """The view of every image of a copy of the demo run whose first object has a hostile label and reason."""
    run_dir = tmp_path_factory.mktemp("view") / "run"
    shutil.copytree(demo_run, run_dir)

    def hostile(rows):
        rows[0]["label"], rows[0]["reason"] = HOSTILE_LABEL, HOSTILE_REASON
        return rows

    recommit(run_dir, "annotations", 0, hostile)
    out = run_dir / "view.html"
    result = runner.invoke(app, ["report", "view", str(run_dir), "--images", "24", "--out", str(out)])
    assert result.exit_code == 0, result.output
    verdicts = duckdb.sql(f"select verdict, label from '{run_dir}/annotations/*.parquet'").fetchall()
    return out, verdicts


def shown(page, selector: str) -> int:
    """How many elements matching `selector` are displayed (checkVisibility alone passes an SVG group that is
    display: none itself)."""
    return page.evaluate(
        f"[...document.querySelectorAll('{selector}')]"
        ".filter((e) => e.checkVisibility() && getComputedStyle(e).display !== 'none').length"
    )


def test_the_view_runs_its_filters_under_its_policy_and_fetches_nothing(browser, view):
    path, objects = view
    w = open_page(browser, path)
    page = w.page
    # The script ran (a policy that refused it would leave the count empty and log an error), and every
    # picture decodes at the size the page draws it.
    assert page.text_content("#f-count") == f"{len(objects)} objects on 24 images shown"
    sizes = page.evaluate(
        """Promise.all([...document.querySelectorAll('svg.pic')].map(async (svg) => {
             const img = new Image(); img.src = svg.querySelector('image').getAttribute('href'); await img.decode();
             return [img.naturalWidth, svg.viewBox.baseVal.width, img.naturalHeight, svg.viewBox.baseVal.height];
           }))"""
    )
    assert len(sizes) == 24 and all(nw == vw > 0 and nh == vh > 0 for nw, vw, nh, vh in sizes)

    rejected = sum(v == "reject" for v, _ in objects)
    page.select_option("#f-verdict", "reject")
    assert page.text_content("#f-count").startswith(f"{rejected} objects on ")
    assert (
        shown(page, "li.obj") == rejected == shown(page, "g.obj") and shown(page, "li.obj[data-verdict=accept]") == 0
    )
    with_rejects = len(
        {
            c
            for c in page.eval_on_selector_all(
                "li.obj[data-verdict=reject]", "es => es.map(e => e.closest('.card').id)"
            )
        }
    )
    assert shown(page, ".card[data-dataset]") == with_rejects < 24

    page.select_option("#f-verdict", "")
    page.fill("#f-label", "CHAIR")  # the filter ignores case
    chairs = sum("chair" in label.lower() for _, label in objects)
    assert 0 < shown(page, "li.obj") == chairs < len(objects)
    page.fill("#f-label", "")
    assert shown(page, "rect.box") == 0
    page.check("#f-boxes")
    assert shown(page, "rect.box") == len(objects)

    # A model's text is shown as text and never runs: no dialog, and the label reads as the model wrote it.
    assert page.locator("li.obj b", has_text='<script>alert("label")</script> chair').count() == 1
    assert page.locator("li.obj", has_text="onerror=alert(1)> the point is on the wall").count() == 1
    assert w.dialogs == [] and w.errors == [] and w.requests == []


def settled_scroll(page, timeout_s: float = 2.0) -> float:
    """The page's scroll position once it stops moving: closing scrolls back in a later event than the one
    that ends the enlarged view."""
    import time

    last, deadline = page.evaluate("scrollY"), time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        time.sleep(0.1)
        now = page.evaluate("scrollY")
        if now == last:
            return now
        last = now
    return last


def test_an_image_opens_large_and_closes_where_the_reviewer_was(browser, view):
    path, _ = view
    page = open_page(browser, path).page
    card = page.locator(".card[data-dataset]").nth(10)
    picture = card.locator("a[href^='#img-']")
    for close in ("Escape", "the cross"):
        picture.scroll_into_view_if_needed()
        where = page.evaluate("scrollY")
        assert where > 2000  # far down the page, where going back to the top would lose the reviewer
        picture.click()
        assert page.evaluate("location.hash") == f"#{card.get_attribute('id')}"
        box = card.bounding_box()
        assert box["width"] > 0.9 * 1280 and box["height"] > 0.9 * 900  # large, over the page
        if close == "Escape":
            page.keyboard.press("Escape")
        else:
            card.locator("a.close").click()
        page.wait_for_selector(".card:target", state="detached", timeout=2000)
        assert settled_scroll(page) == where and card.bounding_box()["width"] < 500, close

    # Opened from a link to the image (`view.html#img-ID`), closing it leaves its card in view.
    linked = open_page(browser, path, fragment=f"#{card.get_attribute('id')}").page
    linked.keyboard.press("Escape")
    linked.wait_for_selector(".card:target", state="detached", timeout=2000)
    top = linked.locator(f"#{card.get_attribute('id')}").bounding_box()["y"]
    assert 0 < top < 900


@pytest.fixture(scope="module")
def crowded_golden(golden, tmp_path_factory):
    """A copy of the demo golden set whose first image has 30 objects, as a dense image has (its overlay kept)."""
    folder = tmp_path_factory.mktemp("golden-page") / "g"
    shutil.copytree(golden, folder)
    rows = load_golden(str(folder))
    first = rows[0]
    extra = [
        first.model_copy(update={"object_id": f"{first.object_id}-{i}", "marker": 100 + i, "human_correct": None})
        for i in range(30 - sum(r.image_id == first.image_id for r in rows))
    ]
    write_golden_index(str(folder), rows + extra)
    return folder / "index.html", first.image_id


def test_the_golden_page_keeps_the_overlay_beside_its_rows(browser, crowded_golden):
    path, image_id = crowded_golden
    w = open_page(browser, path, width=1280, height=900)
    page = w.page
    section = page.locator(f"#img-{image_id}")
    section.locator("tr").last.scroll_into_view_if_needed()
    overlay = section.locator("img").bounding_box()
    assert overlay["y"] >= 0 and overlay["y"] + overlay["height"] <= 900  # in view beside the 30th row
    assert section.locator("tr").last.bounding_box()["x"] > overlay["x"] + overlay["width"]
    assert w.errors == [] and w.requests == []


def test_the_golden_page_on_a_narrow_screen_has_every_column_on_it(browser, crowded_golden):
    path, image_id = crowded_golden
    page = open_page(browser, path, width=800, height=900).page
    assert page.evaluate("document.documentElement.scrollWidth") <= 800
    header = page.locator(f"#img-{image_id} th", has_text="human_correct").bounding_box()
    assert header["x"] + header["width"] <= 800

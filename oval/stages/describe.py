"""Descriptions: a mask-conditioned caption per object, condensed into a noun phrase and a short description."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np

from oval.adapters.base import Captioner, Condensed, Condenser, ModelError
from oval.config import DescribeConfig
from oval.imaging import ImageDecodeError
from oval.masks import BoxMask, MaskLike
from oval.schemas import DescriptionRow
from oval.stages.base import ShardBatch, ShardResult, Stage
from oval.stages.reask import ask_until_valid
from oval.text import clean_text, has_repetition

MAX_LONG_CHARS = 4000
MAX_LABEL_CHARS = 80
MAX_SHORT_CHARS = 300


def check_caption(text: str) -> str | ModelError:
    """A caption fit to condense, or why not."""
    text = clean_text(text, MAX_LONG_CHARS)
    if not text:
        return ModelError("parse", "empty caption")
    if has_repetition(text, n=3, max_repeats=4):
        return ModelError("parse", f"caption repeats itself: {text[:60]!r}")
    return text


def check_condensed(c: Condensed, cfg: DescribeConfig) -> tuple[str, str] | ModelError:
    """A condensed answer fit to become a label, or why not (never coerced into a label silently)."""
    label = clean_text(c.label, MAX_LABEL_CHARS).lower()
    description = clean_text(c.description, MAX_SHORT_CHARS)
    if not label or not description:
        return ModelError("parse", "empty label or description")
    if len(label.split()) > cfg.max_label_words:
        return ModelError("parse", f"label has more than {cfg.max_label_words} words: {label[:60]!r}")
    if has_repetition(label, n=1, max_repeats=2) or has_repetition(description):
        return ModelError("parse", f"repetitive output: {label[:60]!r}")
    return label, description


def caption_items(
    captioner: Captioner,
    items: list[tuple[dict, np.ndarray, MaskLike]],
    done: Callable[[int], None] | None = None,
    each: Callable[[int, str | ModelError], None] | None = None,
) -> list:
    """Captions for (proposal, image, mask) items, in item order: one `describe_many` call, grouped per image
    (`done(n)` as n more are answered, `each(i, answer)` with item i's answer as it returns)."""
    groups: dict[int, list[int]] = defaultdict(list)
    for k, (_, image, _) in enumerate(items):
        groups[id(image)].append(k)
    order = list(groups.values())
    item_of = [k for ks in order for k in ks]  # describe_many's mask count k -> the item it belongs to
    forward = None if each is None else lambda k, answer: each(item_of[k], answer)
    answers = captioner.describe_many([(items[ks[0]][1], [items[k][2] for k in ks]) for ks in order], done, forward)
    flat: list = [None] * len(items)
    for ks, group in zip(order, answers, strict=True):
        for k, a in zip(ks, group, strict=True):
            flat[k] = a
    return flat


def describe_items(
    captioner: Captioner,
    condenser: Condenser,
    items: list[tuple[dict, np.ndarray, MaskLike]],
    cfg: DescribeConfig,
    progress: Callable[[int], None] | None = None,
    stream: bool = True,
) -> tuple[list[str | ModelError], list[tuple[str, str] | ModelError | None]]:
    """Each item's checked caption, and its checked (label, description) (None where the caption failed).

    With a condenser that takes one caption at a time (`submit`, the real server) and `stream`, each caption
    that passes its check is condensed as soon as it returns, while the captioner is still busy with the
    rest of the shard; re-asks (rare) follow in rounds. Every answer is the same as asking in barriers
    (caption the shard, then condense it), so the rows are too: only when requests are sent changes."""
    submit = getattr(condenser, "submit", None) if stream else None
    early: dict[int, Any] = {}  # item -> its condense future, sent as its first caption came back

    def each(i: int, answer: str | ModelError) -> None:
        if not isinstance(answer, ModelError) and isinstance(text := check_caption(answer), str):
            early[i] = submit(text)

    # The live bars count an object once its caption is back (the condense that follows is short); only
    # the first ask reports, so a re-ask never counts an object twice.
    first = caption_items(captioner, items, progress, each if submit is not None else None)
    captions = ask_until_valid(items, lambda sub: caption_items(captioner, sub), check_caption, cfg.max_asks, first)
    ok = [i for i, c in enumerate(captions) if not isinstance(c, ModelError)]
    texts = [captions[i] for i in ok]
    # A caption that needed a re-ask is condensed now; every other one is already on its way.
    late = [i for i in ok if i not in early]
    late_answers = dict(zip(late, condenser.condense([captions[i] for i in late]) if late else [], strict=True))
    first_condensed = [early[i].result() if i in early else late_answers[i] for i in ok]
    checked = ask_until_valid(
        texts, condenser.condense, lambda c: check_condensed(c, cfg), cfg.max_asks, first_condensed
    )
    condensed: list[tuple[str, str] | ModelError | None] = [None] * len(items)
    for i, c in zip(ok, checked, strict=True):
        condensed[i] = c
    return captions, condensed


class DescribeStage(Stage):
    name = "describe"
    output_table = "descriptions"
    output_model = DescriptionRow
    reads = ("proposals",)
    primary = "proposals"
    needs_pixels = True
    adapter_kinds = ("captioner", "condenser")

    def config(self) -> DescribeConfig:
        return self.run.describe

    def process(self, batch: ShardBatch) -> ShardResult:
        out = ShardResult()
        by_image = defaultdict(list)
        for p in batch.rows("proposals"):
            by_image[p["image_id"]].append(p)
        captioner: Captioner = self.adapters["captioner"]  # type: ignore[assignment]
        condenser: Condenser = self.adapters["condenser"]  # type: ignore[assignment]
        cfg = self.run.describe
        # Every object of the shard in one list, so an adapter with `describe_many` (the real servers) keeps
        # the whole shard's requests in flight at once instead of one image's.
        items: list[tuple[dict, np.ndarray, BoxMask]] = []
        for iid, props in by_image.items():
            image = batch.images.get(iid)
            if image is None or isinstance(image, ImageDecodeError):
                for p in props:
                    out.fail(p["object_id"], "decode", f"image {iid} could not be decoded for describe")
                batch.progress(len(props))
                continue
            for p in props:  # each mask as its box: the shard's masks are held until its last request is encoded
                mask = out.proposal_mask(p)
                if mask is None:
                    batch.progress(1)
                else:
                    items.append((p, image, mask))
        captions, condensed = describe_items(captioner, condenser, items, cfg, batch.progress)
        for (p, _, _), caption in zip(items, captions, strict=True):
            if isinstance(caption, ModelError):
                out.fail_model(p["object_id"], caption)
        for (p, _, _), caption, checked in zip(items, captions, condensed, strict=True):
            if checked is None:
                continue
            if isinstance(checked, ModelError):
                out.fail_model(p["object_id"], checked)
                continue
            label, description = checked
            out.rows.append(
                {"object_id": p["object_id"], "long_description": caption, "label": label, "description": description}
            )
        out.count("objects", len(out.rows))
        return out

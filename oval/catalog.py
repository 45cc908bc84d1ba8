"""The demo world: named colours and object categories with their appearance.

Shared knowledge, owned by neither room that uses it: the demo generator (`oval/datasets/demo/`) draws from
it, and the fake adapters (`oval/adapters/fake/`) use it as their "world knowledge" (what a chair tends to
look like), never the ground truth of a particular image; so the fakes do not import the demo dataset.
Categories deliberately share looks (a plate and a clock are both round and white) so that pixel-based
recognition is sometimes wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (200, 40, 40),
    "orange": (235, 130, 30),
    "yellow": (235, 210, 50),
    "green": (50, 150, 60),
    "teal": (30, 140, 140),
    "blue": (40, 70, 200),
    "navy": (25, 30, 90),
    "purple": (120, 50, 160),
    "pink": (235, 140, 180),
    "brown": (120, 75, 40),
    "beige": (215, 200, 165),
    "white": (245, 245, 245),
    "gray": (128, 128, 128),
    "black": (25, 25, 25),
    "light blue": (160, 200, 235),
    "dark green": (25, 80, 35),
}


@dataclass(frozen=True)
class Category:
    name: str
    shape: str  # rect | circle | ellipse | triangle | composite kinds drawn by the generator
    zone: str  # floor | wall | surface
    height: tuple[float, float]  # height range as a fraction of the image height
    aspect: tuple[float, float]  # height / width range
    colours: tuple[str, ...]
    synonyms: tuple[str, ...]
    hard_negatives: tuple[str, ...]


CATEGORIES: tuple[Category, ...] = (
    Category(
        "chair",
        "chair",
        "floor",
        (0.22, 0.34),
        (1.3, 1.8),
        ("red", "blue", "brown", "black"),
        ("seat",),
        ("stool", "bench"),
    ),
    Category(
        "table",
        "table",
        "floor",
        (0.14, 0.2),
        (0.35, 0.6),
        ("brown", "beige", "white"),
        ("desk",),
        ("bench", "counter"),
    ),
    Category(
        "sofa",
        "rect",
        "floor",
        (0.18, 0.26),
        (0.3, 0.5),
        ("navy", "gray", "dark green", "red"),
        ("couch",),
        ("bed", "bench"),
    ),
    Category(
        "cabinet",
        "rect",
        "floor",
        (0.3, 0.45),
        (1.5, 2.4),
        ("brown", "white", "beige"),
        ("cupboard",),
        ("wardrobe", "refrigerator"),
    ),
    Category(
        "refrigerator",
        "rect",
        "floor",
        (0.42, 0.55),
        (1.9, 2.6),
        ("white", "gray"),
        ("fridge",),
        ("cabinet", "wardrobe"),
    ),
    Category(
        "trash can",
        "rect",
        "floor",
        (0.1, 0.15),
        (1.2, 1.6),
        ("gray", "black", "green"),
        ("bin", "waste basket"),
        ("bucket", "flower pot"),
    ),
    Category("box", "rect", "floor", (0.08, 0.14), (0.8, 1.1), ("brown", "beige"), ("carton",), ("suitcase", "crate")),
    Category(
        "plant",
        "plant",
        "floor",
        (0.18, 0.28),
        (1.2, 1.8),
        ("green", "dark green"),
        ("houseplant", "potted plant"),
        ("tree", "bush"),
    ),
    Category(
        "floor lamp",
        "lamp",
        "floor",
        (0.35, 0.5),
        (2.5, 4.0),
        ("yellow", "white", "beige"),
        ("standing lamp",),
        ("desk lamp", "coat rack"),
    ),
    Category(
        "rug",
        "rect",
        "floor",
        (0.05, 0.08),
        (0.12, 0.25),
        ("red", "purple", "teal", "beige"),
        ("carpet", "mat"),
        ("towel", "blanket"),
    ),
    Category(
        "ball",
        "circle",
        "floor",
        (0.05, 0.08),
        (1.0, 1.0),
        ("red", "orange", "yellow", "blue"),
        ("toy ball",),
        ("orange", "plate"),
    ),
    Category(
        "suitcase",
        "rect",
        "floor",
        (0.14, 0.2),
        (1.2, 1.5),
        ("black", "navy", "purple"),
        ("luggage",),
        ("box", "backpack"),
    ),
    Category(
        "window",
        "window",
        "wall",
        (0.18, 0.28),
        (0.8, 1.3),
        ("light blue",),
        ("glass pane",),
        ("mirror", "picture frame"),
    ),
    Category(
        "door", "rect", "wall", (0.5, 0.6), (2.0, 2.5), ("brown", "white"), ("doorway",), ("wardrobe", "cabinet")
    ),
    Category(
        "picture frame",
        "frame",
        "wall",
        (0.1, 0.18),
        (0.7, 1.3),
        ("black", "brown", "yellow"),
        ("painting", "picture"),
        ("mirror", "window"),
    ),
    Category(
        "clock", "clock", "wall", (0.07, 0.1), (1.0, 1.0), ("white", "beige"), ("wall clock",), ("plate", "mirror")
    ),
    Category(
        "mirror",
        "ellipse",
        "wall",
        (0.14, 0.22),
        (1.3, 1.6),
        ("gray", "light blue"),
        ("looking glass",),
        ("window", "picture frame"),
    ),
    Category(
        "television",
        "rect",
        "wall",
        (0.12, 0.18),
        (0.5, 0.65),
        ("black",),
        ("tv", "screen"),
        ("monitor", "picture frame"),
    ),
    Category(
        "poster",
        "rect",
        "wall",
        (0.14, 0.2),
        (1.3, 1.5),
        ("orange", "pink", "teal", "yellow"),
        ("wall poster",),
        ("picture frame", "calendar"),
    ),
    Category(
        "shelf",
        "rect",
        "wall",
        (0.025, 0.04),
        (0.08, 0.15),
        ("brown", "white"),
        ("wall shelf", "ledge"),
        ("rail", "counter"),
    ),
    Category(
        "light switch",
        "rect",
        "wall",
        (0.025, 0.035),
        (1.3, 1.6),
        ("white", "beige"),
        ("switch",),
        ("outlet", "thermostat"),
    ),
    Category(
        "cup",
        "rect",
        "surface",
        (0.03, 0.05),
        (1.1, 1.4),
        ("white", "red", "blue", "yellow"),
        ("mug",),
        ("glass", "vase"),
    ),
    Category(
        "bottle", "rect", "surface", (0.06, 0.09), (2.5, 3.5), ("green", "teal", "blue"), ("flask",), ("vase", "glass")
    ),
    Category(
        "laptop",
        "rect",
        "surface",
        (0.04, 0.06),
        (0.5, 0.7),
        ("gray", "black"),
        ("notebook computer",),
        ("tablet", "book"),
    ),
    Category(
        "book",
        "rect",
        "surface",
        (0.03, 0.05),
        (0.6, 0.9),
        ("red", "blue", "green", "purple", "orange"),
        ("novel",),
        ("notebook", "laptop"),
    ),
    Category(
        "vase",
        "ellipse",
        "surface",
        (0.06, 0.09),
        (1.5, 2.0),
        ("blue", "teal", "white", "pink"),
        ("flower vase",),
        ("bottle", "cup"),
    ),
    Category("plate", "circle", "surface", (0.03, 0.05), (1.0, 1.0), ("white", "beige"), ("dish",), ("clock", "bowl")),
    Category(
        "bowl",
        "ellipse",
        "surface",
        (0.025, 0.04),
        (0.45, 0.6),
        ("white", "orange", "red"),
        ("dish",),
        ("plate", "hat"),
    ),
    Category(
        "desk lamp",
        "lamp",
        "surface",
        (0.09, 0.13),
        (1.6, 2.2),
        ("black", "white", "yellow"),
        ("table lamp",),
        ("floor lamp", "speaker"),
    ),
    Category("apple", "circle", "surface", (0.02, 0.03), (1.0, 1.0), ("red", "green"), ("fruit",), ("ball", "tomato")),
)

# Stuff regions: not objects a detector reports, but a dense segmentor finds them.
WALL = Category(
    "wall",
    "stuff",
    "wall",
    (0.0, 0.0),
    (0.0, 0.0),
    ("beige", "white", "gray", "pink"),
    ("wall surface",),
    ("ceiling", "partition"),
)
FLOOR = Category(
    "floor",
    "stuff",
    "floor",
    (0.0, 0.0),
    (0.0, 0.0),
    ("brown", "gray", "beige"),
    ("flooring", "ground"),
    ("rug", "carpet"),
)

ALL_CATEGORIES: dict[str, Category] = {c.name: c for c in (*CATEGORIES, WALL, FLOOR)}

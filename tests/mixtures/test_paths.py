"""Where a mixture's image paths are relative to: the runs' common dataset folder, or the one given."""

import pytest

from oval.mixtures.paths import NoCommonRoot, common_root, prefix_under, relative_image, resolve_image


def test_the_common_root_is_the_deepest_folder_holding_every_dataset_root():
    assert common_root(["/data/scannet/frames"]) == "/data/scannet/frames"
    assert common_root(["/data/scannet/frames", "/data/coco/train2017"]) == "/data"
    assert common_root(["/data/scannet", "/data/scannet2"]) == "/data"  # folders, not string prefixes
    assert common_root(["s3://b/images/coco", "s3://b/images/nuscenes/"]) == "s3://b/images"
    assert common_root(["s3://b/x", "s3://b/y"]) == "s3://b"
    assert common_root(["/a", "/b"]) == "/"


@pytest.mark.parametrize("roots", [["s3://one/x", "s3://two/x"], ["/data/x", "s3://b/x"], ["s3://b/x", "gs://b/x"]])
def test_roots_without_a_common_folder_are_refused_with_what_to_pass(roots):
    with pytest.raises(NoCommonRoot, match="share no folder: pass --image-root DIR or --absolute-paths"):
        common_root(roots)


def test_paths_are_made_relative_to_the_image_root_and_resolve_back():
    assert prefix_under("/data/coco/train2017", "/data") == "coco/train2017"
    assert prefix_under("s3://b/images", "s3://b/images") == ""
    rel = relative_image(prefix_under("/data/coco/train2017", "/data"), "000001.jpg")
    assert (
        rel == "coco/train2017/000001.jpg" and resolve_image("/mnt/data", rel) == "/mnt/data/coco/train2017/000001.jpg"
    )
    assert resolve_image("s3://b/images/", "a/1.png") == "s3://b/images/a/1.png"
    with pytest.raises(ValueError, match="dataset root /data/coco is not under --image-root /elsewhere"):
        prefix_under("/data/coco", "/elsewhere")
    with pytest.raises(ValueError, match="not under"):
        prefix_under("/data/cocoa", "/data/coco")

from llha_cli.scene_graph import mapping_link, scene_graph


def test_parts_are_sorted_largest_first_and_every_image_is_in_one():
    g = scene_graph(["e", "a", "b", "c", "d"], [("b", "a"), ("c", "b"), ("d", "e")])
    assert g.components == (("a", "b", "c"), ("d", "e"))
    assert not g.connected and g.largest == ("a", "b", "c") and g.images == 5 and g.isolated == []
    g = scene_graph(["a", "b", "c"], [("a", "b")])
    assert g.components == (("a", "b"), ("c",)) and g.isolated == ["c"]
    assert scene_graph(["a", "b", "c"], [("a", "b"), ("b", "c")]).connected


def test_only_ok_verified_pairs_with_enough_inliers_link():
    ok = {"status": "ok", "verified": True, "counts": {"inliers": 15}}
    assert mapping_link(ok)
    assert not mapping_link({**ok, "verified": False})
    assert not mapping_link({**ok, "counts": {"inliers": 14}})
    assert not mapping_link({"status": "failed", "verified": False, "counts": None})

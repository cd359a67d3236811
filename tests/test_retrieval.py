import cv2
import numpy as np
from conftest import random_texture, render_corner_pair

from llha_cli.batch import folder_pairs
from llha_cli.retrieval import global_descriptors, retrieval_neighbours, vlad_vectors


def test_neighbours_are_the_most_similar_each_pair_once():
    v = np.array([[1, 0], [0.9, 0.1], [0, 1], [0.1, 0.9]], np.float32)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    assert retrieval_neighbours(v, 1) == [(0, 1), (2, 3)]
    assert retrieval_neighbours(v[:1], 3) == []


def test_views_of_one_scene_find_each_other_among_unrelated_images(tmp_path):
    for i in range(3):  # three views of one textured corner, three unrelated textures
        _, b, *_ = render_corner_pair(seed=0, angle_deg=3.0 * i, centre2=(0.1 * i, 0.02 * i, 0.05 * i))
        cv2.imwrite(str(tmp_path / f"a{i}.png"), b)
        cv2.imwrite(str(tmp_path / f"b{i}.png"), random_texture(240, 320, seed=10 + i))
    (tmp_path / "c_broken.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    paths = sorted(tmp_path.iterdir())
    vectors = global_descriptors(paths)
    assert np.allclose(np.linalg.norm(vectors[:-1], axis=1), 1) and not vectors[-1].any()  # broken: zero
    np.testing.assert_array_equal(vectors, global_descriptors(paths, workers=1))  # deterministic
    pairs = retrieval_neighbours(vectors[:-1], 2)
    names = [p.name for p in paths]
    corner = {(names[i], names[j]) for i, j in pairs if names[i][0] == names[j][0] == "a"}
    assert corner == {("a0.png", "a1.png"), ("a0.png", "a2.png"), ("a1.png", "a2.png")}


def test_folder_pairs_add_retrieval_pairs_to_the_window(tmp_path):
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"{i}.png"), random_texture(120, 160, seed=i))
    window = {(p.name1, p.name2) for p in folder_pairs(tmp_path, window=1)}
    both = {(p.name1, p.name2) for p in folder_pairs(tmp_path, window=1, retrieval=2)}
    only = {(p.name1, p.name2) for p in folder_pairs(tmp_path, retrieval=2)}
    assert window < both and only <= both and len(only) >= 5 and window | only == both
    assert vlad_vectors([np.zeros((0, 128), np.float32)]).shape == (1, 0)


def test_mapping_pairs_switch_from_all_pairs_to_window_and_retrieval(tmp_path, monkeypatch):
    import llha_cli.batch as batch

    for i in range(6):
        cv2.imwrite(str(tmp_path / f"{i}.png"), random_texture(120, 160, seed=i))
    assert len(batch.mapping_pairs(tmp_path)) == 15  # a small folder: all pairs
    assert batch.mapping_pairing(20) == (None, None) and batch.mapping_pairing(21) == (5, 10)
    assert batch.mapping_pairing(100) == (5, 10) and batch.mapping_pairing(101) == (10, 20)
    monkeypatch.setattr(batch, "MAPPING_PAIRING", ((5, None, None), (None, 1, 2)))
    got = {(p.name1, p.name2) for p in batch.mapping_pairs(tmp_path)}
    want = {(p.name1, p.name2) for p in folder_pairs(tmp_path, window=1, retrieval=2)}
    assert got == want and len(got) < 15

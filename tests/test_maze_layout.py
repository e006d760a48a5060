import numpy as np
import pytest

from sims.maze import layout


def test_parse_valid_grid():
    lay = layout.parse("#####\n#..##\n#...#\n#####\n", name="t")
    assert lay.shape == (4, 5)
    assert lay.walls[1, 1] == np.False_ and lay.walls[1, 3] == np.True_
    assert len(lay.free_cells) == 5
    assert layout.parse(lay.to_text()).walls.tolist() == lay.walls.tolist()


@pytest.mark.parametrize(
    "text, message",
    [
        ("####\n#..#\n#.#\n####\n", "<string>:3: row has 3 cells"),
        ("####\n#.x#\n####\n", "<string>:2:3: unknown character 'x'"),
        ("####\n####\n", "no free cell"),
        ("\n\n", "empty layout"),
    ],
)
def test_malformed_layouts_name_the_line(text, message):
    with pytest.raises(layout.MazeLayoutError, match=message):
        layout.parse(text)


def test_load_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "ragged.txt"
    bad.write_text("###\n#.\n###\n")
    with pytest.raises(layout.MazeLayoutError, match=r"ragged\.txt:2"):
        layout.load(bad)
    with pytest.raises(FileNotFoundError, match="not found"):
        layout.load(tmp_path / "missing.txt")


def test_shipped_layouts_and_official_split():
    split = layout.official_split()
    assert len(split["train"]) == 9 and len(split["val"]) == 3
    assert sorted(split["test"]) == ["omaze", "random_shape4", "room"]
    for name in split["train"] + split["val"] + split["test"]:
        lay = layout.load(name)
        assert lay.shape == (20, 20)


def test_shipped_layouts_match_reference_data(shared_data):
    for name in layout.shipped_names():
        ref = np.load(shared_data / "mazes" / f"{name}.npy")
        assert np.array_equal(layout.load(name).walls, ref == 1), name

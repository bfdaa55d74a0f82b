"""The poses table: lossless round trip, aliases, and errors that name the file and row."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.errors import PosesError
from occlusion_cli.io.transforms import PosesTable, read_poses, write_poses


def test_round_trip_is_lossless(tmp_path):
    rng = np.random.default_rng(0)
    table = PosesTable(frames=[f"{i:03d}.pcd" for i in range(5)], stamps_ns=np.arange(5) * 33_333_333 + 7,
                       poses=rng.normal(size=(5, 3)), v=np.array([0.1, np.nan, 0.3, 0.4, 0.5]), omega=rng.normal(size=5))
    write_poses(tmp_path / "p.csv", table)
    back = read_poses(tmp_path / "p.csv")
    assert back.frames == table.frames
    np.testing.assert_array_equal(back.stamps_ns, table.stamps_ns)
    np.testing.assert_array_equal(back.poses, table.poses)
    np.testing.assert_array_equal(back.v, table.v)  # NaN (empty cell) preserved
    np.testing.assert_array_equal(back.omega, table.omega)


def test_hand_written_with_comments_aliases_no_commands(tmp_path):
    (tmp_path / "p.csv").write_text("# my run\nframe,stamp_ns,x_m,y_m,yaw_rad\n\na.pcd,10,1,2,0.5\nb.pcd,20,1.5,2,0.6\n")
    t = read_poses(tmp_path / "p.csv")
    assert t.frames == ["a.pcd", "b.pcd"] and t.v is None and not t.has_commands
    np.testing.assert_array_equal(t.poses[1], [1.5, 2.0, 0.6])


@pytest.mark.parametrize(
    "text, needle",
    [
        ("frame,stamp_ns,x,y\na,1,0,0\n", "missing column(s) yaw"),
        ("frame,stamp_ns,x,y,yaw\na,1,0,zero,0\n", "row 2: column 'y'"),
        ("frame,stamp_ns,x,y,yaw\na,2,0,0,0\nb,2,0,0,0\n", "row 3: stamp_ns 2 is not after"),
        ("frame,stamp_ns,x,y,yaw\na,1.5,0,0,0\n", "must be an integer"),
        ("frame,stamp_ns,x,y,yaw\na,1,0,inf,0\n", "must be finite"),
        ("frame,stamp_ns,x,y,yaw\n", "no rows"),
        ("frame,stamp_ns,x,y,yaw\na,1,0\n", "row 2: 3 cells"),
    ],
)
def test_errors_name_file_and_row(tmp_path, text, needle):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(PosesError) as info:
        read_poses(path)
    assert needle in str(info.value) and str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(PosesError, match="no such poses file"):
        read_poses(tmp_path / "none.csv")

"""Bad command lines: a one-line error and exit 2, before any work; files whole or absent."""

import os
import shutil

import numpy as np
import pytest
from PIL import Image

import gmds_jax
from gmds_jax import datasets
from gmds_jax._files import atomic_path, check_output_folder, check_output_path
from gmds_jax.cli import main


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli-errors")
    for name, cls, seed in (("a_quad.png", "quadruped", 11), ("b_star.png", "star", 3)):
        art = datasets.articulated_shape(cls, seed=seed)
        Image.fromarray(np.where(art.mask, 0, 255).astype(np.uint8)).save(folder / name)
    return folder


@pytest.fixture
def no_work(monkeypatch):
    """Loading a shape (the first piece of work of every command) fails the test."""

    def load_shape(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(gmds_jax, "load_shape", load_shape)


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "no message"
    assert "Traceback" not in "\n".join(err)
    return err[-1]


def _unwritable_folders(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {"under /proc": "/proc/gmds-jax-test", "below a file": str(a_file / "sub")}


@pytest.mark.parametrize("where", ["under /proc", "below a file"])
@pytest.mark.parametrize(
    "command",
    [
        lambda img, out: ["matrix", str(img), "--out", out + "/D.npy"],
        lambda img, out: ["matrix", str(img), "--out", "D.npy", "--plot", out + "/space.png"],
        lambda img, out: ["shape", str(img / "a_quad.png"), "--plot", out + "/fig.png"],
        lambda img, out: [
            "compare",
            str(img / "a_quad.png"),
            str(img / "b_star.png"),
            "--plot",
            out + "/c.png",
        ],
        lambda img, out: [
            "correspond",
            str(img / "a_quad.png"),
            str(img / "b_star.png"),
            "--plot",
            out + "/c.png",
        ],
        lambda img, out: [
            "partial",
            str(img / "a_quad.png"),
            str(img / "b_star.png"),
            "--plot",
            out + "/p.svg",
        ],
        lambda img, out: ["demo", "--out", out],
    ],
)
def test_unwritable_outputs_are_refused_before_any_work(
    images, tmp_path, capsys, no_work, command, where
):
    out = _unwritable_folders(tmp_path)[where]
    assert main(command(images, out)) == 2
    message = _error(capsys)
    assert (
        out in message or os.path.dirname(out) in message
    )  # the user's path, not a temporary file
    assert ".tmp" not in message and "/." not in message


@pytest.mark.parametrize(
    "argv, expected",
    [
        (lambda img, tmp: ["matrix", str(img), "--out", str(tmp)], "is a directory"),
        (lambda img, tmp: ["matrix", str(img), "--out", ""], "empty"),
        (
            lambda img, tmp: [
                "matrix",
                str(img),
                "--out",
                str(tmp / "D.npy"),
                "--plot",
                str(tmp / "s.xyz"),
            ],
            "unsupported file type .xyz",
        ),
        (
            lambda img, tmp: [
                "correspond",
                str(img / "a_quad.png"),
                str(img / "b_star.png"),
                "--plot",
                str(tmp / "c.xyz"),
            ],
            "unsupported file type",
        ),
        (lambda img, tmp: ["shape", str(img / "a_quad.png"), "--plot", str(tmp)], "is a directory"),
        (lambda img, tmp: ["demo", "--out", str(img / "a_quad.png")], "not a folder"),
        (
            lambda img, tmp: ["demo", "--out", str(tmp / "d"), "--classes", "human", "unicorn"],
            "unknown class(es) 'unicorn'",
        ),
        (
            lambda img, tmp: ["matrix", str(tmp / "missing"), "--out", str(tmp / "D.npy")],
            "not a directory",
        ),
        (
            lambda img, tmp: ["matrix", str(img / "a_quad.png"), "--out", str(tmp / "D.npy")],
            "not a directory",
        ),
    ],
)
def test_bad_output_and_input_locations(images, tmp_path, capsys, no_work, argv, expected):
    assert main(argv(images, tmp_path)) == 2
    assert expected in _error(capsys)
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    "argv, option",
    [
        (["shape", "x.png", "--samples", "0"], "--samples"),
        (["shape", "x.png", "--samples", "2.5"], "--samples"),
        (["shape", "x.png", "--source", "-1"], "--source"),
        (["shape", "x.png", "--n-vertices", "0"], "--n-vertices"),
        (["shape", "x.png", "--threshold", "nan"], "--threshold"),
        (["shape", "x.png", "--threshold", "dark"], "--threshold"),
        (["compare", "a.png", "b.png", "--n-samples", "2"], "--n-samples"),
        (["partial", "a.png", "b.png", "--crispness", "inf"], "--crispness"),
        (["partial", "a.png", "b.png", "--crispness", "0.5"], "--crispness"),
        (["partial", "a.png", "b.png", "--delta", "0"], "--delta"),
        (["partial", "a.png", "b.png", "--delta", "1.5"], "--delta"),
        (["partial", "a.png", "b.png", "--lambdas", "0.1", "-0.2"], "--lambdas"),
        (["matrix", ".", "--out", "D.npy", "--batch-size", "0"], "--batch-size"),
        (["matrix", ".", "--out", "D.npy", "--threads", "-2"], "--threads"),
        (["demo", "--poses", "0"], "--poses"),
    ],
)
def test_bad_option_values_are_refused_by_the_parser(capsys, no_work, argv, option):
    assert main(argv) == 2
    message = _error(capsys)
    assert f"argument {option}" in message


def test_source_vertex_is_checked_before_any_output(images, tmp_path, capsys):
    fig = tmp_path / "fig.png"
    assert (
        main(
            [
                "shape",
                str(images / "a_quad.png"),
                "--source",
                "99999",
                "--n-vertices",
                "200",
                "--plot",
                str(fig),
            ]
        )
        == 2
    )
    captured = capsys.readouterr()
    assert captured.out == "" and "--source 99999 is not a vertex: the mesh has" in captured.err
    assert not fig.exists()


def test_compare_checks_the_canonical_forms_samples_before_solving(images, capsys, monkeypatch):
    def solve(*args, **kwargs):
        raise AssertionError("solved before checking")

    monkeypatch.setattr(gmds_jax, "gromov_hausdorff", solve)
    assert (
        main(
            [
                "compare",
                str(images / "a_quad.png"),
                str(images / "b_star.png"),
                "--n-vertices",
                "80",
            ]
        )
        == 2
    )
    assert "canonical-forms distance uses 100 samples" in _error(capsys)


def test_matrix_skips_its_own_outputs_and_names_bad_files(images, tmp_path, capsys):
    folder = tmp_path / "shapes"
    shutil.copytree(images, folder)
    shutil.copy(
        folder / "a_quad.png", folder / "space.png"
    )  # an earlier run's figure, inside the folder
    out = folder / "D.npy"
    assert (
        main(
            [
                "matrix",
                str(folder),
                "--out",
                str(out),
                "--plot",
                str(folder / "space.png"),
                "--n-vertices",
                "200",
                "--n-samples",
                "10",
            ]
        )
        == 0
    )
    assert "skipping this command's own output(s)" in capsys.readouterr().err
    assert (folder / "D.names.txt").read_text().split() == ["a_quad.png", "b_star.png"]
    # A file that is not an image: the error names it, on its own line (the progress bar ended).
    (folder / "c_broken.png").write_bytes(b"not a png")
    assert (
        main(
            [
                "matrix",
                str(folder),
                "--out",
                str(tmp_path / "E.npy"),
                "--n-vertices",
                "200",
                "--n-samples",
                "10",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert last.startswith("gmds-jax matrix: error: ") and "c_broken.png" in last
    assert not (tmp_path / "E.npy").exists()


def test_check_output_helpers(tmp_path):
    assert check_output_path(tmp_path / "new" / "deeper" / "f.npy") == str(
        tmp_path / "new" / "deeper" / "f.npy"
    )
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert check_output_folder(tmp_path / "out") == str(tmp_path / "out")
    with pytest.raises(ValueError, match="unsupported file type .txt"):
        check_output_path(tmp_path / "f.txt", "--plot", ("png", "pdf"))


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_written_files_honour_the_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        target = tmp_path / f"m{umask:o}.json"
        with atomic_path(target) as tmp:
            with open(tmp, "w") as fh:
                fh.write("{}")
        plain = tmp_path / f"plain{umask:o}"
        plain.write_text("{}")
    finally:
        os.umask(previous)
    assert target.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_path_errors_name_the_users_path(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError) as info:
        with atomic_path(blocker / "out.npy"):
            pass
    assert str(blocker / "out.npy") in str(info.value)


def _two_discs(tmp_path, width: int, second: tuple[int, int]):
    """A PNG (black on white) of a disc of radius 20 at x = 30 and a second one (x, radius)."""
    yy, xx = np.mgrid[:80, :width]
    x, r = second
    two = ((xx - 30) ** 2 + (yy - 40) ** 2 < 20**2) | ((xx - x) ** 2 + (yy - 40) ** 2 < r**2)
    path = tmp_path / "two.png"
    Image.fromarray(np.where(two, 0, 255).astype(np.uint8)).save(path)
    return path


@pytest.mark.filterwarnings("default::UserWarning")
def test_warnings_are_one_line_each_on_stderr(tmp_path, capsys, monkeypatch):
    """A loading warning reaches the user as one line naming the command and the file (above
    any progress bar), not as the library's source line; stdout stays the result's."""
    from gmds_jax.preprocess import mesh_cache

    monkeypatch.setenv(mesh_cache.ENV, "off")
    path = _two_discs(tmp_path, width=80, second=(68, 5))
    assert main(["shape", str(path), "--n-vertices", "100"]) == 0
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gmds-jax shape: UserWarning: ")
    assert "2 connected components" in lines[0] and "keeping the largest" in lines[0]
    assert "connected components" not in out


def test_an_image_of_two_shapes_is_refused_unless_told(tmp_path, capsys, monkeypatch):
    """Two components of comparable size: a one-line error naming the way out, exit 2 (not
    half an image meshed); --on-multiple ignore keeps the largest."""
    from gmds_jax.preprocess import mesh_cache

    monkeypatch.setenv(mesh_cache.ENV, "off")
    path = _two_discs(tmp_path, width=120, second=(90, 12))
    assert main(["shape", str(path), "--n-vertices", "100"]) == 2
    line = _error(capsys)
    assert "second largest" in line and "--on-multiple ignore" in line
    assert main(["shape", str(path), "--n-vertices", "100", "--on-multiple", "ignore"]) == 0
    assert '"vertices"' in capsys.readouterr().out

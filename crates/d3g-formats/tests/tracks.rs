//! Track files (ETH/UCY `frame person x y`): a real slice parses, and every kind of bad
//! file is refused with the file, the line and what was expected.

use d3g_formats::tracks::{parse_tracks, read_tracks};
use std::path::Path;

fn slice(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/pedestrians/slices")
        .join(name)
}

#[test]
fn a_real_slice_parses() {
    let t = read_tracks(&slice("zara01_head.txt")).unwrap();
    assert_eq!(t.frames.len(), 31, "frames 0, 10, …, 300");
    assert_eq!(t.frame_step(), Some(10));
    assert_eq!(t.frames[0].frame, 0);
    assert_eq!(t.frames[0].people[0], (1, [13.449, 3.938]));
    assert!(t.people() > 5);
}

#[test]
fn spaces_comments_blank_lines_and_integer_valued_floats_are_accepted() {
    let t = parse_tracks(
        "t.txt",
        "# a comment\n\n780.0 1 8.457 3.588\n780\t2\t1.0\t2.0\n786 1 9.1 3.6\n",
    )
    .unwrap();
    assert_eq!(t.frames.len(), 2);
    assert_eq!(t.frames[0].people.len(), 2);
    assert_eq!(t.frames[1].frame, 786);
}

fn refused(text: &str) -> String {
    parse_tracks("scene.txt", text).unwrap_err().to_string()
}

#[test]
fn bad_lines_name_the_file_the_line_and_what_was_expected() {
    let cases = [
        (
            "0\t1\t1.0\t2.0\n0\t2\t1.0\n",
            "scene.txt, line 2",
            "3 column(s), expected 4",
        ),
        (
            "0\t1\t1.0\t2.0\n10\t1\t1.0\t2.0\t5\n",
            "line 2",
            "5 column(s)",
        ),
        ("x\t1\t1.0\t2.0\n", "line 1", "frame `x` is not an integer"),
        (
            "0\t1.5\t1.0\t2.0\n",
            "line 1",
            "person `1.5` is not a non-negative integer",
        ),
        ("0\t-3\t1.0\t2.0\n", "line 1", "person `-3`"),
        (
            "0\t1\tabc\t2.0\n",
            "line 1",
            "x `abc` is not a finite number",
        ),
        (
            "0\t1\t1.0\tinf\n",
            "line 1",
            "y `inf` is not a finite number",
        ),
        ("0\t1\t1.0\tNaN\n", "line 1", "y `NaN`"),
        (
            "0\t1\t1.0\t2.0\n10\t1\t1.0\t2.0\n5\t2\t1.0\t2.0\n",
            "line 3",
            "frame 5 comes after frame 10",
        ),
        (
            "0\t1\t1.0\t2.0\n0\t2\t1.0\t2.0\n0\t1\t3.0\t2.0\n",
            "line 3",
            "person 1 appears twice in frame 0",
        ),
    ];
    for (text, place, what) in cases {
        let e = refused(text);
        assert!(
            e.contains("scene.txt") && e.contains(place) && e.contains(what),
            "{text:?}: {e}"
        );
    }
}

#[test]
fn empty_missing_and_binary_files_are_refused() {
    assert!(refused("").contains("scene.txt: no tracks"));
    assert!(refused("# only a comment\n\n").contains("no tracks"));
    let e = read_tracks(Path::new("/nonexistent/scene.txt"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot read track file `/nonexistent/scene.txt`"),
        "{e}"
    );
    let dir = std::env::temp_dir().join(format!("d3g-tracks-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bin = dir.join("bin.txt");
    std::fs::write(&bin, b"0\t1\t1.0\t2.0\n\xff\xfe\x00").unwrap();
    let e = read_tracks(&bin).unwrap_err().to_string();
    assert!(e.contains("line 2") && e.contains("not UTF-8"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

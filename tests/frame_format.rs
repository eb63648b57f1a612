//! The table files are the ones polars wrote, byte for byte: artifact digests hash them, so
//! `src/artifact/frame.rs` (polars' Parquet encoder without the polars data-frame crates, and
//! our own CSV writer) must reproduce what polars 0.55 wrote before it.
//!
//! - `tests/fixtures/frames/`: Parquet + CSV pairs written by polars (`Frame::write` of softq
//!   at fe0f287, the last commit on polars): real stage tables with NaN, negative zero and
//!   every float magnitude. Each is read and written again; both files must come out equal.
//! - `results/**/*.csv` (the committed reference run, written by polars' CSV writer): every
//!   file parsed and written again must come out equal (string columns quoted as polars does).
//! - `SOFTQ_FRAME_CHECK_DIR=<results/cache> cargo test --release --test frame_format -- --ignored`
//!   checks every table of a whole artifact cache written by a polars build (done for the
//!   change: the standard run's cache and a 528 001-row table of two row groups).

use std::path::{Path, PathBuf};

use softq::artifact::{Frame, Values};
use softq::report::diff::parse_csv;

mod common;

/// Reads `<stem>.parquet`, writes it again, and compares both files with the originals.
fn rewrite_matches(parquet: &Path, scratch: &Path) -> Result<(), String> {
    let frame = Frame::read_parquet(parquet).map_err(|e| format!("{}: {e}", parquet.display()))?;
    let stem = parquet.file_stem().unwrap().to_string_lossy().to_string();
    std::fs::create_dir_all(scratch).unwrap();
    frame.write(scratch, &stem).unwrap();
    for ext in ["parquet", "csv"] {
        let original = parquet.with_extension(ext);
        if !original.exists() {
            continue;
        }
        let ours = std::fs::read(scratch.join(format!("{stem}.{ext}"))).unwrap();
        let theirs = std::fs::read(&original).unwrap();
        if ours != theirs {
            let at = ours.iter().zip(&theirs).position(|(a, b)| a != b);
            return Err(format!(
                "{}: {} bytes written, {} expected, first difference at byte {at:?}",
                original.display(),
                ours.len(),
                theirs.len()
            ));
        }
    }
    Ok(())
}

fn parquet_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            parquet_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "parquet") {
            out.push(path);
        }
    }
}

#[test]
fn polars_written_tables_are_written_again_byte_for_byte() {
    let mut files = Vec::new();
    parquet_files(&common::repo().join("tests/fixtures/frames"), &mut files);
    assert!(files.len() >= 4, "{files:?}");
    let scratch = common::scratch("frame_fixtures");
    for f in &files {
        rewrite_matches(f, &scratch).unwrap();
    }
}

#[test]
#[ignore = "needs SOFTQ_FRAME_CHECK_DIR: an artifact cache written by a polars build"]
fn a_whole_polars_cache_is_written_again_byte_for_byte() {
    let dir = PathBuf::from(std::env::var("SOFTQ_FRAME_CHECK_DIR").expect("SOFTQ_FRAME_CHECK_DIR"));
    let mut files = Vec::new();
    parquet_files(&dir, &mut files);
    assert!(
        !files.is_empty(),
        "no Parquet files under {}",
        dir.display()
    );
    let scratch = common::scratch("frame_cache");
    let failures: Vec<String> = files
        .iter()
        .filter_map(|f| rewrite_matches(f, &scratch).err())
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {}:\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
    eprintln!("{} tables written again byte for byte", files.len());
}

#[test]
fn the_committed_result_tables_are_written_again_byte_for_byte() {
    let mut n = 0;
    for exp in std::fs::read_dir(common::repo().join("results"))
        .unwrap()
        .flatten()
    {
        if !exp.path().is_dir() {
            continue;
        }
        for file in std::fs::read_dir(exp.path()).unwrap().flatten() {
            let path = file.path();
            if path.extension().is_none_or(|e| e != "csv") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let rows = parse_csv(&text);
            let (header, body) = rows.split_first().unwrap();
            let mut frame = Frame::new();
            for (c, name) in header.iter().enumerate() {
                let cells: Vec<String> = body.iter().map(|r| r[c].clone()).collect();
                // A column is numeric when every cell is a number in its shortest form.
                let numbers: Option<Vec<f64>> = cells
                    .iter()
                    .map(|s| {
                        let v: f64 = s.parse().ok()?;
                        (zmij::Buffer::new().format(v) == s).then_some(v)
                    })
                    .collect();
                match numbers {
                    Some(v) if !v.is_empty() => frame.push_f64(name, v),
                    _ => frame.push(name, Values::Str(cells)),
                }
            }
            assert_eq!(
                String::from_utf8(frame.csv_bytes()).unwrap(),
                text,
                "{}",
                path.display()
            );
            n += 1;
        }
    }
    assert!(n >= 20, "only {n} result tables");
}

#[test]
fn damaged_parquet_files_are_errors_never_panics() {
    let good =
        std::fs::read(common::repo().join("tests/fixtures/frames/evaluate_table.parquet")).unwrap();
    let scratch = common::scratch("frame_damaged");
    std::fs::create_dir_all(&scratch).unwrap();
    let path = scratch.join("t.parquet");
    let truncated: Vec<Vec<u8>> = (0..good.len())
        .step_by(97)
        .map(|n| good[..n].to_vec())
        .collect();
    let flipped: Vec<Vec<u8>> = (0..good.len())
        .step_by(53)
        .map(|at| {
            let mut bad = good.clone();
            bad[at] ^= 0x5a;
            bad
        })
        .collect();
    let is_error = |bytes: &[u8]| -> bool {
        std::fs::write(&path, bytes).unwrap();
        std::panic::catch_unwind(|| Frame::read_parquet(&path).is_err())
            .unwrap_or_else(|_| panic!("{} bytes: the reader panicked", bytes.len()))
    };
    // Every truncation is an error; a flipped byte is an error or decodes (a value byte may
    // still decode: the manifest's SHA-256 refuses such a file before it is read).
    for bytes in &truncated {
        assert!(
            is_error(bytes),
            "{} of {} bytes read as a table",
            bytes.len(),
            good.len()
        );
    }
    for bytes in &flipped {
        is_error(bytes);
    }
}

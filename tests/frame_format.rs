//! Tables are named by their values, not their bytes: a table's digest
//! (`softq::artifact::digest::table_digest`) covers column names, types, row order and the
//! bits of the values, so the writer of the files (polars' before, Apache Arrow's `parquet`
//! crate and the `csv` crate now) is not part of what counts as "the same result".
//!
//! - `tests/fixtures/frames/`: Parquet + CSV pairs written by polars (`Frame::write` of softq
//!   at fe0f287, the last commit on polars): real stage tables with NaN and every float
//!   magnitude. Each is read by the `parquet` crate, checked cell by cell against
//!   polars' CSV, written again and read back: one table, one digest, other bytes.
//! - `results/**/*.csv` (the committed reference run): every file parsed and written again
//!   with the `csv` crate reads back to the same cells.
//! - `SOFTQ_FRAME_CHECK_DIR=<results/cache> cargo test --release --test frame_format -- --ignored`
//!   checks every table of a whole artifact cache the same way.

use std::path::{Path, PathBuf};

use softq::artifact::digest::table_digest;
use softq::artifact::{Frame, Values};
use softq::report::diff::parse_csv;

mod common;

/// The cells of a CSV file as text, header first.
fn cells(path: &Path) -> Vec<Vec<String>> {
    parse_csv(&std::fs::read_to_string(path).unwrap())
}

/// A frame's cells as its CSV shows them (numbers in their shortest round-trip form).
fn frame_cells(frame: &Frame) -> Vec<Vec<String>> {
    parse_csv(&String::from_utf8(frame.csv_bytes()).unwrap())
}

/// Reads `parquet`, compares it with the CSV beside it (when there is one), writes it again
/// and reads that back: the same columns, the same bits, the same digest.
fn same_table_again(parquet: &Path, scratch: &Path) -> Result<(), String> {
    let frame = Frame::read_parquet(parquet).map_err(|e| format!("{}: {e}", parquet.display()))?;
    let csv = parquet.with_extension("csv");
    if csv.exists() && frame_cells(&frame) != cells(&csv) {
        return Err(format!(
            "{}: cells differ from {}",
            parquet.display(),
            csv.display()
        ));
    }
    let stem = parquet.file_stem().unwrap().to_string_lossy().to_string();
    std::fs::create_dir_all(scratch).unwrap();
    frame.write(scratch, &stem).unwrap();
    let again = Frame::read_parquet(&scratch.join(format!("{stem}.parquet"))).unwrap();
    let bits = |f: &Frame| -> Vec<(String, Vec<u64>, Vec<String>)> {
        f.columns
            .iter()
            .map(|(n, v)| match v {
                Values::F64(x) => (n.clone(), x.iter().map(|x| x.to_bits()).collect(), vec![]),
                Values::Str(x) => (n.clone(), vec![], x.clone()),
            })
            .collect()
    };
    if bits(&again) != bits(&frame) || table_digest(&again) != table_digest(&frame) {
        return Err(format!(
            "{}: written again, it reads back different",
            parquet.display()
        ));
    }
    if cells(&scratch.join(format!("{stem}.csv"))) != frame_cells(&frame) {
        return Err(format!(
            "{}: its CSV reads back different",
            parquet.display()
        ));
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
fn polars_written_tables_read_and_written_again_are_the_same_table() {
    let mut files = Vec::new();
    parquet_files(&common::repo().join("tests/fixtures/frames"), &mut files);
    assert!(files.len() >= 4, "{files:?}");
    let scratch = common::scratch("frame_fixtures");
    for f in &files {
        same_table_again(f, &scratch).unwrap();
        // Other bytes (another writer), one digest: that is what logical digests are for.
        let stem = f.file_stem().unwrap().to_string_lossy().to_string();
        let ours = std::fs::read(scratch.join(format!("{stem}.parquet"))).unwrap();
        assert_ne!(ours, std::fs::read(f).unwrap(), "{}", f.display());
    }
    // The fixtures hold the values these checks are about: NaN among them.
    let numbers: Vec<f64> = files
        .iter()
        .flat_map(|f| Frame::read_parquet(f).unwrap().columns)
        .filter_map(|(_, v)| match v {
            Values::F64(x) => Some(x),
            Values::Str(_) => None,
        })
        .flatten()
        .collect();
    assert!(numbers.iter().any(|x| x.is_nan()), "no NaN in the fixtures");
}

#[test]
fn row_group_sizes_and_writers_do_not_change_a_digest_values_names_and_order_do() {
    let n = 1000;
    let mut frame = Frame::new();
    // Every kind of f64 bit pattern a table may hold: −0, NaN, ±inf, subnormals, extremes.
    let special = [
        -0.0,
        f64::NAN,
        f64::INFINITY,
        -f64::INFINITY,
        5e-324,
        f64::MAX,
        -f64::MIN_POSITIVE,
    ];
    frame.push_f64(
        "x",
        (0..n)
            .map(|i| special.get(i).copied().unwrap_or((i as f64).sin() * 1e-300))
            .collect(),
    );
    frame.push(
        "s",
        Values::Str((0..n).map(|i| format!("r{i},\"q\"\n")).collect()),
    );
    let scratch = common::scratch("frame_row_groups");
    std::fs::create_dir_all(&scratch).unwrap();
    let mut digests = Vec::new();
    let mut bytes = Vec::new();
    for (name, group) in [("one", n), ("many", 7)] {
        let path = scratch.join(format!("{name}.parquet"));
        frame.write_parquet_file(&path, group).unwrap();
        let back = Frame::read_parquet(&path).unwrap();
        let bits = |f: &Frame| match &f.columns[0].1 {
            Values::F64(x) => x.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            Values::Str(_) => unreachable!(),
        };
        assert_eq!(bits(&back), bits(&frame), "row groups of {group}");
        assert_eq!(back.columns[1], frame.columns[1]);
        digests.push(table_digest(&back));
        bytes.push(std::fs::read(&path).unwrap());
    }
    assert_eq!(digests[0], digests[1]);
    assert_ne!(
        bytes[0], bytes[1],
        "the two files differ in their row groups"
    );
    // A string cell with a comma, a quote and a line break survives the CSV round trip.
    let text = String::from_utf8(frame.csv_bytes()).unwrap();
    assert_eq!(parse_csv(&text)[1][1], "r0,\"q\"\n");
    // One changed value, a renamed column or a swapped row is another table.
    let base = table_digest(&frame);
    let mut changed = frame.clone();
    if let Values::F64(x) = &mut changed.columns[0].1 {
        x[500] = f64::from_bits(x[500].to_bits() ^ 1);
    }
    assert_ne!(table_digest(&changed), base);
    let mut renamed = frame.clone();
    renamed.columns[1].0 = "t".into();
    assert_ne!(table_digest(&renamed), base);
    let mut swapped = frame.clone();
    for (_, v) in &mut swapped.columns {
        match v {
            Values::F64(x) => x.swap(0, 1),
            Values::Str(x) => x.swap(0, 1),
        }
    }
    assert_ne!(table_digest(&swapped), base);
}

#[test]
#[ignore = "needs SOFTQ_FRAME_CHECK_DIR: an artifact cache"]
fn every_table_of_a_cache_reads_back_as_the_same_table() {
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
        .filter_map(|f| same_table_again(f, &scratch).err())
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {}:\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
    eprintln!(
        "{} tables read, written and read back the same",
        files.len()
    );
}

#[test]
fn the_committed_result_tables_read_back_the_same_through_the_csv_writer() {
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
            let rows = cells(&path);
            let (header, body) = rows.split_first().unwrap();
            let mut frame = Frame::new();
            for (c, name) in header.iter().enumerate() {
                let column: Vec<String> = body.iter().map(|r| r[c].clone()).collect();
                // A column is numeric when every cell is a number in its shortest form.
                let numbers: Option<Vec<f64>> = column
                    .iter()
                    .map(|s| {
                        let v: f64 = s.parse().ok()?;
                        (zmij::Buffer::new().format(v) == s).then_some(v)
                    })
                    .collect();
                match numbers {
                    Some(v) if !v.is_empty() => frame.push_f64(name, v),
                    _ => frame.push(name, Values::Str(column)),
                }
            }
            assert_eq!(frame_cells(&frame), rows, "{}", path.display());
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

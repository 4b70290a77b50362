//! The runs, live records and people of [`crate::export`] as Parquet, typed: the same columns
//! in the same order as the CSV (the live records' and people's rows add their run's
//! `planner` and `map`), text as dictionary-encoded `STRING`s (null where the CSV cell is
//! empty), counts and seeds as unsigned 64-bit integers, measured values as `DOUBLE`s (null
//! where undefined), times as `TIMESTAMP(MICROS, true)`. The times are the robot's clock:
//! seconds since the Unix epoch on a robot, since its start in a simulator, written as
//! timestamps all the same (a simulator's come out in January 1970). Pages are compressed
//! with zstd.
//!
//! One file, or a Hive-style folder partitioned by some text columns
//! (`<folder>/planner=dwa/map=office02/part-0.parquet`), the partition columns left out of
//! the files as Hive does, every value percent-encoded so that no name leaves the folder.
//!
//! ```
//! use fleet_aggregator::parquet::{write_parquet, Rows};
//! use fleet_proto::report::RunReport;
//!
//! let runs = [RunReport::builder("bot1", "r-1", "dwa").map("office02").build()];
//! let mut out = Vec::new();
//! write_parquet(&Rows::Runs(&runs), &mut out)?;
//! assert_eq!(&out[..4], b"PAR1");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use ::parquet::basic::{
    Compression, LogicalType, Repetition, TimeUnit, Type as Physical, ZstdLevel,
};
use ::parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
use ::parquet::errors::ParquetError;
use ::parquet::file::properties::{WriterProperties, WriterVersion};
use ::parquet::file::writer::{SerializedColumnWriter, SerializedFileWriter};
use ::parquet::schema::types::{Type, TypePtr};
use fleet_proto::archive::LiveRecord;
use fleet_proto::report::RunReport;

use crate::export::{
    label_keys, people_rows, person_row, record_row, run_header, run_row, Cell, ExportError,
    EXPORT_PEOPLE_COLUMNS, EXPORT_RECORD_COLUMNS,
};

/// The fields a runs export can be partitioned by.
pub const RUN_PARTITION_FIELDS: [&str; 5] = ["planner", "map", "robot", "task", "outcome"];

/// The fields an export of live records or people can be partitioned by.
pub const RECORD_PARTITION_FIELDS: [&str; 3] = ["planner", "map", "robot"];

/// The folder name of a null or empty partition value, as Hive and Spark write it.
pub const HIVE_DEFAULT_PARTITION: &str = "__HIVE_DEFAULT_PARTITION__";

/// Rows of a row group at most: readers (DuckDB, Polars) read row groups in parallel.
const ROW_GROUP_ROWS: usize = 128 * 1024;

/// What an export writes: the runs, or the live records or people with the runs they belong
/// to (for each row's `planner` and `map`; null when the run's report is not there).
#[derive(Clone, Copy)]
pub enum Rows<'a> {
    Runs(&'a [RunReport]),
    Records {
        records: &'a [LiveRecord],
        runs: &'a [RunReport],
    },
    People {
        records: &'a [LiveRecord],
        runs: &'a [RunReport],
    },
}

impl Rows<'_> {
    /// What the rows are, in words.
    pub fn name(&self) -> &'static str {
        match self {
            Rows::Runs(_) => "runs",
            Rows::Records { .. } => "live records",
            Rows::People { .. } => "people",
        }
    }

    /// The fields these rows can be partitioned by.
    pub fn partition_fields(&self) -> &'static [&'static str] {
        match self {
            Rows::Runs(_) => &RUN_PARTITION_FIELDS,
            Rows::Records { .. } | Rows::People { .. } => &RECORD_PARTITION_FIELDS,
        }
    }

    /// Whether the rows can be partitioned by each of `by`: an error naming the first that
    /// they cannot, with the fields they can.
    pub fn check_partition(&self, by: &[String]) -> Result<(), ExportError> {
        let valid = self.partition_fields();
        match by.iter().find(|f| !valid.contains(&f.as_str())) {
            None => Ok(()),
            Some(field) => Err(ExportError::PartitionField {
                rows: self.name(),
                field: field.clone(),
                valid: valid.join(", "),
            }),
        }
    }

    /// The rows as a table: column names, their kinds of cell, and each row's cells.
    fn table(&self) -> Table<'_> {
        match *self {
            Rows::Runs(runs) => {
                let keys = label_keys(runs);
                let names = run_header(runs);
                // Every row has the same kinds of cell: a report with nothing set says them
                // when there is no run.
                let kinds = run_row(&RunReport::builder("", "", "").build(), &keys)
                    .iter()
                    .map(kind)
                    .collect();
                Table {
                    names,
                    kinds,
                    len: runs.len(),
                    row: Box::new(move |i| run_row(&runs[i], &keys)),
                }
            }
            Rows::Records { records, runs } => {
                let joined = RunKeys::new(runs);
                let kinds = record_row(&sample_record()).iter().map(kind).collect();
                with_run_keys(&EXPORT_RECORD_COLUMNS, kinds, records.len(), move |i| {
                    let l = &records[i];
                    let mut row = record_row(l);
                    row.extend(joined.cells(l));
                    row
                })
            }
            Rows::People { records, runs } => {
                let joined = RunKeys::new(runs);
                let people: Vec<(&LiveRecord, usize)> = people_rows(records).collect();
                let kinds = person_row(&sample_record(), 0).iter().map(kind).collect();
                with_run_keys(&EXPORT_PEOPLE_COLUMNS, kinds, people.len(), move |i| {
                    let (l, k) = people[i];
                    let mut row = person_row(l, k);
                    row.extend(joined.cells(l));
                    row
                })
            }
        }
    }
}

/// The planner and map of each run, by (robot, run_id): the first report of a run wins.
struct RunKeys<'a>(HashMap<(&'a str, &'a str), (&'a str, &'a str)>);

impl<'a> RunKeys<'a> {
    fn new(runs: &'a [RunReport]) -> Self {
        let mut keys = HashMap::with_capacity(runs.len());
        for r in runs {
            keys.entry((r.robot.as_str(), r.run_id.as_str()))
                .or_insert((r.planner.as_str(), r.map.as_deref().unwrap_or_default()));
        }
        RunKeys(keys)
    }

    /// The `planner` and `map` cells of `l`'s run: empty (null) when its report is not there.
    fn cells(&self, l: &LiveRecord) -> [Cell; 2] {
        let (planner, map) = self
            .0
            .get(&(l.robot.as_str(), l.run_id.as_str()))
            .copied()
            .unwrap_or_default();
        [Cell::Text(planner.into()), Cell::Text(map.into())]
    }
}

/// A live record with one person: its rows' kinds of cell are every row's, which the
/// columns fix, whether there are rows or not.
fn sample_record() -> LiveRecord {
    LiveRecord {
        robot: String::new(),
        run_id: String::new(),
        seq: 0,
        record: fleet_proto::report::Record {
            people: vec![fleet_proto::report::Person::default()],
            ..Default::default()
        },
    }
}

/// A table of `len` rows in `columns` (of `kinds`) and then `planner` and `map`, the rows
/// made by `row`.
fn with_run_keys<'a>(
    columns: &[&str],
    mut kinds: Vec<Kind>,
    len: usize,
    row: impl Fn(usize) -> Vec<Cell> + 'a,
) -> Table<'a> {
    let mut names: Vec<String> = columns.iter().map(|c| c.to_string()).collect();
    names.extend(["planner".to_owned(), "map".to_owned()]);
    kinds.extend([Kind::Text, Kind::Text]);
    Table {
        names,
        kinds,
        len,
        row: Box::new(row),
    }
}

/// What a column holds, and so its Parquet type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// `OPTIONAL BYTE_ARRAY (STRING)`, null where empty.
    Text,
    /// `REQUIRED INT64 (INTEGER(64, false))`.
    Count,
    /// `OPTIONAL INT64 (INTEGER(64, false))`.
    Int,
    /// `OPTIONAL DOUBLE`.
    Num,
    /// `REQUIRED DOUBLE`.
    Real,
    /// `OPTIONAL INT64 (TIMESTAMP(MICROS, true))`, null where not a finite time in range.
    Time,
}

fn kind(cell: &Cell) -> Kind {
    match cell {
        Cell::Text(_) => Kind::Text,
        Cell::Count(_) => Kind::Count,
        Cell::Int(_) => Kind::Int,
        Cell::Num(_) => Kind::Num,
        Cell::Real(_) => Kind::Real,
        Cell::Time(_) => Kind::Time,
    }
}

/// Rows as columns of named kinds; each row made when written, a row group at a time.
struct Table<'a> {
    names: Vec<String>,
    kinds: Vec<Kind>,
    len: usize,
    row: Box<dyn Fn(usize) -> Vec<Cell> + 'a>,
}

/// Seconds as microseconds since the epoch; `None` where not finite or beyond an `i64`.
fn micros(seconds: f64) -> Option<i64> {
    let us = (seconds * 1e6).round();
    // i64::MAX as f64 rounds up to 2^63, itself out of range.
    (us.is_finite() && us >= i64::MIN as f64 && us < i64::MAX as f64).then_some(us as i64)
}

fn parquet_error(what: impl Into<String>) -> impl FnOnce(ParquetError) -> ExportError {
    let what = what.into();
    move |source| ExportError::Parquet { what, source }
}

/// The Parquet field of a column.
fn field(name: &str, kind: Kind) -> Result<TypePtr, ParquetError> {
    let unsigned = Some(LogicalType::integer(64, false));
    let (physical, logical, repetition) = match kind {
        Kind::Text => (
            Physical::BYTE_ARRAY,
            Some(LogicalType::String),
            Repetition::OPTIONAL,
        ),
        Kind::Count => (Physical::INT64, unsigned, Repetition::REQUIRED),
        Kind::Int => (Physical::INT64, unsigned, Repetition::OPTIONAL),
        Kind::Num => (Physical::DOUBLE, None, Repetition::OPTIONAL),
        Kind::Real => (Physical::DOUBLE, None, Repetition::REQUIRED),
        Kind::Time => (
            Physical::INT64,
            Some(LogicalType::timestamp(true, TimeUnit::MICROS)),
            Repetition::OPTIONAL,
        ),
    };
    Ok(Arc::new(
        Type::primitive_type_builder(name, physical)
            .with_repetition(repetition)
            .with_logical_type(logical)
            .build()?,
    ))
}

/// The writer's properties: dictionaries on (text columns repeat a few names), zstd pages.
fn properties() -> Result<WriterProperties, ParquetError> {
    Ok(WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_dictionary_enabled(true)
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3)?))
        .set_created_by(format!("fleet-aggregator {}", env!("CARGO_PKG_VERSION")))
        .build())
}

/// Writes `rows` as one Parquet file to `out`.
pub fn write_parquet(rows: &Rows, out: impl Write + Send) -> Result<(), ExportError> {
    let table = rows.table();
    let all: Vec<usize> = (0..table.len).collect();
    write_file(&table, &[], &all, out)
}

/// Writes `rows` into a new folder `dir`, Hive-style: one `part-0.parquet` in
/// `<field>=<value>/` folders, one level per field of `by` in that order, without the
/// partition columns. Values are [`hive_value`]s. `dir` may exist if it is empty. Returns
/// the files written, in order of their partition values.
pub fn write_hive(rows: &Rows, dir: &Path, by: &[String]) -> Result<Vec<PathBuf>, ExportError> {
    rows.check_partition(by)?;
    let table = rows.table();
    let columns: Vec<usize> = by
        .iter()
        .map(|f| table.names.iter().position(|n| n == f))
        .collect::<Option<_>>()
        .ok_or_else(|| ExportError::PartitionField {
            rows: rows.name(),
            field: by.join(","),
            valid: rows.partition_fields().join(", "),
        })?;
    check_new_folder(dir)?;
    std::fs::create_dir_all(dir)?;
    let mut parts: BTreeMap<Vec<String>, Vec<usize>> = BTreeMap::new();
    for i in 0..table.len {
        let row = (table.row)(i);
        let key = columns
            .iter()
            .map(|&c| match &row[c] {
                Cell::Text(t) => t.clone(),
                _ => String::new(),
            })
            .collect();
        parts.entry(key).or_default().push(i);
    }
    let mut files = Vec::with_capacity(parts.len());
    for (values, part) in parts {
        let mut folder = dir.to_owned();
        for (f, v) in by.iter().zip(&values) {
            folder.push(format!("{f}={}", hive_value(v)));
        }
        std::fs::create_dir_all(&folder)?;
        let path = folder.join("part-0.parquet");
        let out = std::fs::File::create(&path).map(std::io::BufWriter::new)?;
        write_file(&table, &columns, &part, out)?;
        files.push(path);
    }
    Ok(files)
}

/// Whether a partitioned export may write into `dir`: it does not exist, or is an empty
/// folder. Nothing there is ever overwritten.
pub fn check_new_folder(dir: &Path) -> Result<(), ExportError> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => match entries.next() {
            None => Ok(()),
            Some(_) => Err(ExportError::FolderNotEmpty(dir.to_owned())),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        // Not a folder: a file, say.
        Err(_) if dir.exists() => Err(ExportError::FolderNotEmpty(dir.to_owned())),
        Err(e) => Err(e.into()),
    }
}

/// A partition value as a folder name: each byte of a character that a path or Hive would
/// read otherwise (`/`, `\`, `=`, `%`, `:`, quotes, globs, control characters...) as `%XX`,
/// the rest as it is; [`HIVE_DEFAULT_PARTITION`] for an empty value. `<field>=` comes before
/// it, so no value names `.` or `..`.
pub fn hive_value(value: &str) -> String {
    if value.is_empty() {
        return HIVE_DEFAULT_PARTITION.to_owned();
    }
    let mut out = String::with_capacity(value.len());
    for c in value.chars() {
        let escaped = c.is_control()
            || matches!(
                c,
                '"' | '#'
                    | '%'
                    | '\''
                    | '*'
                    | '/'
                    | ':'
                    | '='
                    | '?'
                    | '\\'
                    | '{'
                    | '['
                    | ']'
                    | '^'
                    | '<'
                    | '>'
                    | '|'
            );
        if escaped {
            let mut bytes = [0; 4];
            for b in c.encode_utf8(&mut bytes).bytes() {
                out.push_str(&format!("%{b:02X}"));
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Writes rows `rows` of `table` to `out`, without the columns `skip`.
fn write_file(
    table: &Table,
    skip: &[usize],
    rows: &[usize],
    out: impl Write + Send,
) -> Result<(), ExportError> {
    let columns: Vec<usize> = (0..table.names.len())
        .filter(|c| !skip.contains(c))
        .collect();
    let fields = columns
        .iter()
        .map(|&c| field(&table.names[c], table.kinds[c]))
        .collect::<Result<Vec<_>, _>>()
        .map_err(parquet_error("schema"))?;
    let schema = Type::group_type_builder("schema")
        .with_fields(fields)
        .build()
        .map_err(parquet_error("schema"))?;
    let props = properties().map_err(parquet_error("writer properties"))?;
    let mut writer = SerializedFileWriter::new(out, Arc::new(schema), Arc::new(props))
        .map_err(parquet_error("file header"))?;
    for group in rows.chunks(ROW_GROUP_ROWS) {
        let cells: Vec<Vec<Cell>> = group.iter().map(|&i| (table.row)(i)).collect();
        let mut rg = writer
            .next_row_group()
            .map_err(parquet_error("row group"))?;
        for &c in &columns {
            let name = &table.names[c];
            let mut col = rg
                .next_column()
                .map_err(parquet_error(format!("column {name}")))?
                .ok_or_else(|| ExportError::Parquet {
                    what: format!("column {name}"),
                    source: ParquetError::General("the schema has fewer columns".into()),
                })?;
            write_column(&mut col, table.kinds[c], cells.iter().map(|row| &row[c]))
                .map_err(parquet_error(format!("column {name}")))?;
            col.close()
                .map_err(parquet_error(format!("column {name}")))?;
        }
        rg.close().map_err(parquet_error("row group"))?;
    }
    writer.close().map_err(parquet_error("file footer"))?;
    Ok(())
}

/// Writes `cells` into a column of `kind`: values and, for optional columns, definition
/// levels (0 null, 1 a value).
fn write_column<'c>(
    col: &mut SerializedColumnWriter,
    kind: Kind,
    cells: impl Iterator<Item = &'c Cell>,
) -> Result<(), ParquetError> {
    let mismatch = || ParquetError::General(format!("a cell is not of the column's kind {kind:?}"));
    let mut defs: Vec<i16> = Vec::new();
    match kind {
        Kind::Text => {
            let mut values = Vec::new();
            for cell in cells {
                let Cell::Text(t) = cell else {
                    return Err(mismatch());
                };
                defs.push(i16::from(!t.is_empty()));
                if !t.is_empty() {
                    values.push(ByteArray::from(t.as_str()));
                }
            }
            col.typed::<ByteArrayType>()
                .write_batch(&values, Some(&defs), None)?;
        }
        Kind::Count | Kind::Int | Kind::Time => {
            let mut values = Vec::new();
            for cell in cells {
                // UINT64 is stored as the bits of an INT64.
                let v = match (kind, cell) {
                    (Kind::Count, Cell::Count(v)) => Some(*v as i64),
                    (Kind::Int, Cell::Int(v)) => v.map(|v| v as i64),
                    (Kind::Time, Cell::Time(t)) => micros(*t),
                    _ => return Err(mismatch()),
                };
                defs.push(i16::from(v.is_some()));
                values.extend(v);
            }
            let defs = (kind != Kind::Count).then_some(defs.as_slice());
            col.typed::<Int64Type>().write_batch(&values, defs, None)?;
        }
        Kind::Num | Kind::Real => {
            let mut values = Vec::new();
            for cell in cells {
                let v = match (kind, cell) {
                    (Kind::Num, Cell::Num(v)) => *v,
                    (Kind::Real, Cell::Real(v)) => Some(*v),
                    _ => return Err(mismatch()),
                };
                defs.push(i16::from(v.is_some()));
                values.extend(v);
            }
            let defs = (kind == Kind::Num).then_some(defs.as_slice());
            col.typed::<DoubleType>().write_batch(&values, defs, None)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hive_values_stay_one_folder_and_read_back() {
        assert_eq!(hive_value("dwa"), "dwa");
        assert_eq!(hive_value(""), HIVE_DEFAULT_PARTITION);
        assert_eq!(hive_value("../../etc"), "..%2F..%2Fetc");
        assert_eq!(hive_value("a/b"), "a%2Fb");
        assert_eq!(hive_value("x=y"), "x%3Dy");
        assert_eq!(hive_value("50%"), "50%25");
        assert_eq!(hive_value("a\\b"), "a%5Cb");
        assert_eq!(hive_value("t\n1"), "t%0A1");
        assert_eq!(hive_value("é ü"), "é ü", "letters and spaces stay");
        for v in [
            "../../etc",
            "a/b",
            "x=y",
            "..",
            ".",
            "\u{0}",
            "%2F",
            "\u{85}",
        ] {
            let name = format!("planner={}", hive_value(v));
            let path = Path::new(&name);
            assert_eq!(path.components().count(), 1, "{v:?} -> {name}");
            assert!(!name.contains('/') && !name.contains('\0'), "{name}");
            assert_eq!(
                decode(&hive_value(v)),
                v,
                "percent-decoding gives the value back"
            );
        }
    }

    /// Percent-decoding, as DuckDB and Spark read a partition value.
    fn decode(s: &str) -> String {
        let bytes = s.as_bytes();
        let mut out = Vec::new();
        let mut i = 0;
        while i < bytes.len() {
            if bytes[i] == b'%' {
                out.push(u8::from_str_radix(&s[i + 1..i + 3], 16).unwrap());
                i += 3;
            } else {
                out.push(bytes[i]);
                i += 1;
            }
        }
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn times_are_microseconds_or_null() {
        assert_eq!(micros(1.5), Some(1_500_000));
        assert_eq!(micros(-0.25), Some(-250_000));
        assert_eq!(micros(1_800_000_000.123456), Some(1_800_000_000_123_456));
        assert_eq!(micros(f64::NAN), None);
        assert_eq!(micros(f64::INFINITY), None);
        assert_eq!(micros(1e300), None);
    }

    #[test]
    fn every_column_has_a_kind_and_partitions_are_checked() {
        let runs = [RunReport::builder("a", "r", "dwa").build()];
        let records: [LiveRecord; 0] = [];
        for rows in [
            Rows::Runs(&runs),
            Rows::Records {
                records: &records,
                runs: &runs,
            },
            Rows::People {
                records: &records,
                runs: &runs,
            },
        ] {
            let t = rows.table();
            assert_eq!(t.names.len(), t.kinds.len(), "{}", rows.name());
            for f in rows.partition_fields() {
                let c = t.names.iter().position(|n| n == f).unwrap();
                assert_eq!(t.kinds[c], Kind::Text, "{f}");
            }
        }
        let err = Rows::Records {
            records: &records,
            runs: &runs,
        }
        .check_partition(&["planner".into(), "task".into()])
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("\"task\"") && err.contains("planner, map, robot"),
            "{err}"
        );
        assert!(Rows::Runs(&runs)
            .check_partition(&["outcome".into(), "task".into()])
            .is_ok());
    }
}

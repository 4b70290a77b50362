//! `fleet-aggregator`: collects runs from a fleet, archives them, serves statistics.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleet_aggregator::archive::{self, Archive, ArchiveConfig};
use fleet_aggregator::client;
use fleet_aggregator::collect::{self, CollectorOptions, Sink};
use fleet_aggregator::compare::{CompareQuery, Family};
use fleet_aggregator::matching::{self, Known};
use fleet_aggregator::table::{self, render, StatsFormat};
use fleet_core::stats::{FleetStatsOf, GroupedStatsOf};
use fleet_edge::{init_logging, shutdown_signal, ZenohArgs};
use fleet_proto::groups::{GroupField, GroupedStats};
use fleet_proto::metrics::AnyMetric;
use fleet_proto::report::RunReport;
use fleet_proto::stats::{FleetStats, RunsRead, StatsFilter, StatsQuery};

/// Live records are allocated by the collectors and freed by the archive's writer thread:
/// glibc's allocator serialises that on its arena locks (the writer waited on them more than
/// it wrote), mimalloc frees across threads without them.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Collects the run reports of every robot of a fleet over Zenoh, records each evaluation
/// session to MCAP, and answers per-planner statistics to any Zenoh client.
#[derive(Parser)]
#[command(name = "fleet-aggregator", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Collects reports and live records, acknowledges each report once archived, serves
    /// `<prefix>/stats`, `<prefix>/stats/<planner>` and `<prefix>/runs/<robot>/<run_id>`.
    Run(Box<RunArgs>),
    /// Asks the running aggregators for fleet statistics and prints them. When several answer
    /// (one per site, say), their runs are merged by (robot, run_id), each counted once.
    Stats(Box<StatsArgs>),
    /// Computes the same statistics offline from archived sessions; with --d-safe, first
    /// re-evaluates every archived run's live records with the metrics engine.
    Report(Box<ReportArgs>),
    /// Compares every planner with a baseline on paired runs (same task and seed): median
    /// differences with bootstrap intervals, Wilcoxon signed-rank tests, rank-biserial
    /// effect sizes, McNemar's test of the success rates, Holm-corrected p-values.
    Compare(Box<CompareArgs>),
    /// Rewrites an MCAP file that a crash left unfinished into a valid indexed file with every
    /// message of its complete chunks.
    Recover {
        #[arg(value_name = "FILE.mcap")]
        file: PathBuf,
    },
    /// Writes archived runs and live records for analysis tools: one row per run with every
    /// metric and label, one row per live record with its run's keys (CSV; JSON Lines for
    /// files ending in .jsonl; Parquet for .parquet, or Hive-partitioned Parquet folders with
    /// --partition-by), as pandas reads them without arguments.
    Export(Box<ExportArgs>),
}

#[derive(clap::Args)]
struct ExportArgs {
    /// Archive files, or folders of them.
    #[arg(required = true, value_name = "ARCHIVE.mcap")]
    archives: Vec<PathBuf>,
    /// Where the runs go (CSV; JSON Lines if the name ends in .jsonl, Parquet if .parquet;
    /// with --partition-by, a new folder of Parquet files).
    #[arg(long, value_name = "FILE")]
    runs: Option<PathBuf>,
    /// Where the live records go, with their run's planner and map in Parquet (CSV; JSON
    /// Lines if the name ends in .jsonl, Parquet if .parquet; with --partition-by, a folder).
    #[arg(long, value_name = "FILE")]
    records: Option<PathBuf>,
    /// Where the people seen at the live records go, one row per person at a record, map
    /// frame (CSV; JSON Lines if the name ends in .jsonl, Parquet if .parquet; with
    /// --partition-by, a folder).
    #[arg(long, value_name = "FILE")]
    people: Option<PathBuf>,
    /// Write each output as a new folder of Parquet files partitioned Hive-style by these
    /// fields, comma-separated: `<folder>/planner=dwa/map=office02/part-0.parquet`, without
    /// the partition columns. Runs: planner, map, robot, task, outcome; live records and
    /// people: planner, map, robot.
    #[arg(long, value_name = "FIELDS")]
    partition_by: Option<String>,
}

#[derive(clap::Args)]
struct ReportArgs {
    /// Archive files, or folders of them.
    #[arg(required_unless_present = "live", value_name = "ARCHIVE.mcap")]
    archives: Vec<PathBuf>,
    /// Re-evaluate the runs from their archived live records with this safety distance, m.
    #[arg(long, value_name = "M")]
    d_safe: Option<f64>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = StatsFormat::Table)]
    format: StatsFormat,
    /// Also write the HTML report (one self-contained file) here.
    #[arg(long, value_name = "FILE.html")]
    html: Option<PathBuf>,
    /// Where the maps' images are for the HTML report: `<DIR>/<map>/map.yaml` or
    /// `<DIR>/<map>.yaml` (map_server files, as `maps/mrpb/`).
    #[arg(long, value_name = "DIR")]
    maps: Option<PathBuf>,
    /// The baseline of the HTML report's paired comparison (default: the first by name).
    #[arg(long)]
    baseline: Option<String>,
    /// Which tests one correction of the HTML report's comparison covers: metric, all or bh
    /// (as `compare --family`).
    #[arg(long, value_enum, default_value_t = FamilyArg::Metric)]
    family: FamilyArg,
    /// Which runs each metric is read on: by_metric (safety over every run, efficiency and
    /// smoothness over reached runs) or all.
    #[arg(long, value_enum, default_value_t = RunsArg::ByMetric)]
    runs: RunsArg,
    /// Group the statistics by these fields, comma-separated (planner, map, task, robot,
    /// label.<key>), as `stats --group-by`: every metric, the extra and social ones among
    /// them, per group.
    #[arg(long, value_name = "FIELDS")]
    group_by: Option<String>,
    /// With --group-by: the metrics to show (comma-separated names, or mrpb, extra, social)
    /// [default: every metric].
    #[arg(long, value_name = "METRICS", requires = "group_by")]
    metrics: Option<String>,
    /// Take the runs from the running aggregators (plus the live records of any archives
    /// given, for the trajectories).
    #[arg(long)]
    live: bool,
    #[command(flatten)]
    live_args: LiveArgs,
}

#[derive(clap::Args)]
struct RunArgs {
    /// This aggregator's name, in its liveliness token and acknowledgements.
    #[arg(long, default_value = "main")]
    name: String,
    /// The prefix of every fleet key.
    #[arg(long, default_value = "fleet")]
    prefix: String,
    /// How often to ask the agents' spools for reports not seen yet, seconds.
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    resync: f64,
    /// Where the MCAP files of the sessions go. Earlier sessions' files there are read back
    /// at start (and recovered first if a crash left them unfinished).
    #[arg(long, default_value = "fleet-archive", value_name = "DIR")]
    archive: PathBuf,
    /// Do not archive; then no report is acknowledged (agents keep them in their spools).
    #[arg(long)]
    no_archive: bool,
    /// Start a new archive file past this size, MiB.
    #[arg(long, default_value_t = 256, value_name = "MIB")]
    rotate_mib: u64,
    /// Start a new archive file past this age, minutes.
    #[arg(long, default_value_t = 60.0, value_name = "MIN")]
    rotate_minutes: f64,
    /// Where the maps are (`<DIR>/<map>/map.yaml` or `<DIR>/<map>.yaml`, map_server files as
    /// `maps/mrpb/`): the archive holds the grid of each map the runs drove on, for Foxglove.
    #[arg(long, value_name = "DIR")]
    maps: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(clap::Args)]
struct StatsArgs {
    #[command(flatten)]
    filter: FilterArgs,
    /// Group the statistics by these fields: planner, map, task, robot, label.<key>
    /// (comma-separated, at most 4).
    #[arg(long, value_name = "FIELDS")]
    group_by: Option<String>,
    /// With --group-by: the metrics to show (comma-separated names, or mrpb, extra, social)
    /// [default: every metric].
    #[arg(long, value_name = "METRICS", requires = "group_by")]
    metrics: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = StatsFormat::Table)]
    format: StatsFormat,
    #[command(flatten)]
    live: LiveArgs,
}

#[derive(clap::Args)]
struct CompareArgs {
    #[command(flatten)]
    filter: FilterArgs,
    /// The planner the others are compared with (default: the first by name).
    #[arg(long)]
    baseline: Option<String>,
    /// Compare on these metrics (repeatable, or comma-separated; default: every metric with
    /// pairs).
    #[arg(long = "metric", value_name = "METRIC")]
    metrics: Vec<String>,
    /// The bootstrap's seed.
    #[arg(long, default_value_t = fleet_aggregator::compare::DEFAULT_SEED)]
    seed: u64,
    /// Which tests one correction covers: metric (Holm within each metric, across the
    /// planners), all (Holm over every test of the answer) or bh (Benjamini-Hochberg within
    /// each metric).
    #[arg(long, value_enum, default_value_t = FamilyArg::Metric)]
    family: FamilyArg,
    /// Compare the runs of these archive files or folders instead of asking the aggregators.
    #[arg(long = "archive", value_name = "ARCHIVE")]
    archives: Vec<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = StatsFormat::Table)]
    format: StatsFormat,
    #[command(flatten)]
    live: LiveArgs,
}

/// Where the running aggregators are.
#[derive(clap::Args)]
struct LiveArgs {
    /// The prefix of every fleet key.
    #[arg(long, default_value = "fleet")]
    prefix: String,
    /// How long to wait for the aggregators' answers, seconds.
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    timeout: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Which runs.
#[derive(clap::Args)]
struct FilterArgs {
    /// Only these planners (repeatable, or comma-separated).
    #[arg(long)]
    planner: Vec<String>,
    /// Only these maps.
    #[arg(long)]
    map: Vec<String>,
    /// Only these robots.
    #[arg(long)]
    robot: Vec<String>,
    /// Only these outcomes (reached, collided, timeout, aborted).
    #[arg(long)]
    outcome: Vec<String>,
    /// Only runs started since (RFC 3339, or seconds since the Unix epoch).
    #[arg(long)]
    since: Option<String>,
    /// Only these tasks (`unknown`: runs without a task).
    #[arg(long)]
    task: Vec<String>,
    /// Only runs with this label (KEY=VALUE, repeatable; several values of one key: any).
    #[arg(long = "label", value_name = "KEY=VALUE")]
    labels: Vec<String>,
    /// Which runs each metric is read on: by_metric (safety over every run, efficiency and
    /// smoothness over reached runs) or all (every metric over every run).
    #[arg(long, value_enum, default_value_t = RunsArg::ByMetric)]
    runs: RunsArg,
}

/// `--family`: which tests one correction covers ([`Family`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum FamilyArg {
    Metric,
    All,
    Bh,
}

impl FamilyArg {
    fn family(self) -> Family {
        match self {
            FamilyArg::Metric => Family::Metric,
            FamilyArg::All => Family::All,
            FamilyArg::Bh => Family::Bh,
        }
    }
}

/// `--runs`: which runs each metric is read on ([`RunsRead`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum RunsArg {
    #[value(name = "by_metric")]
    ByMetric,
    All,
}

impl RunsArg {
    fn read(self) -> RunsRead {
        match self {
            RunsArg::ByMetric => RunsRead::ByMetric,
            RunsArg::All => RunsRead::All,
        }
    }
}

impl FilterArgs {
    /// The typed filter, built from the arguments as `StatsFilter::from_query` would build it
    /// from the same values (lists split on `,` or `|`, each item once).
    fn filter(&self) -> anyhow::Result<StatsFilter> {
        use fleet_proto::stats::{list_items, parse_time, FilterError};
        let items = |name: &str, values: &[String]| -> anyhow::Result<Vec<String>> {
            for v in values {
                if list_items([v.as_str()]).is_empty() {
                    let e = FilterError::EmptyValue { name: name.into() };
                    return Err(anyhow::Error::from(e).context("bad filter"));
                }
            }
            Ok(list_items(values.iter().map(String::as_str)))
        };
        let mut filter = StatsFilter {
            planner: items("planner", &self.planner)?,
            map: items("map", &self.map)?,
            robot: items("robot", &self.robot)?,
            task: items("task", &self.task)?,
            runs: self.runs.read(),
            ..StatsFilter::default()
        };
        for name in items("outcome", &self.outcome)? {
            let outcome = fleet_proto::report::Outcome::from_name(&name)
                .ok_or(FilterError::UnknownOutcome { value: name })
                .context("bad filter")?;
            if !filter.outcome.contains(&outcome) {
                filter.outcome.push(outcome);
            }
        }
        if let Some(since) = &self.since {
            filter.since = Some(parse_time(since.trim()).context("bad filter")?);
        }
        for l in &self.labels {
            let (k, v) =
                fleet_proto::task::parse_label(l).with_context(|| format!("--label {l}"))?;
            let name = format!("{}{k}", fleet_proto::stats::LABEL_PARAMETER);
            let values = items(&name, &[v])?;
            let known = filter.labels.entry(k).or_default();
            for v in values {
                if !known.contains(&v) {
                    known.push(v);
                }
            }
        }
        Ok(filter)
    }
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// The largest Zenoh message the aggregator takes in, bytes: four times a batch's bound.
const MAX_MESSAGE_BYTES: usize = 4 * fleet_proto::bounds::MAX_BATCH_BYTES;

fn run(mut args: RunArgs) -> anyhow::Result<ExitCode> {
    if !(args.resync.is_finite() && args.resync > 0.0) {
        anyhow::bail!(
            "--resync must be a number of seconds above 0, got {}",
            args.resync
        );
    }
    let mut options = CollectorOptions::new(&args.name);
    options.prefix = args.prefix.clone();
    options.resync_period = Duration::from_secs_f64(args.resync);
    let archive = if args.no_archive {
        None
    } else {
        // One aggregator per folder, locked before recovery touches any file in it.
        let lock = archive::lock_folder(&args.archive)?;
        (options.preload, options.preload_conflicts) = load_archive(&args.archive)?;
        let session = format!(
            "session-{}",
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis())
                .unwrap_or(0)
        );
        let mut config = ArchiveConfig::new(&args.archive, session);
        config.max_bytes = args.rotate_mib.max(1) << 20;
        config.maps = args.maps.clone();
        config.max_duration = Duration::from_secs_f64(args.rotate_minutes.max(0.1) * 60.0);
        config.settings = [
            ("aggregator", args.name.clone()),
            ("prefix", args.prefix.clone()),
            ("version", env!("CARGO_PKG_VERSION").to_owned()),
            ("resync_seconds", args.resync.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
        Some(Arc::new(Archive::start_locked(config, lock)?))
    };
    // No message the aggregator takes in is large (a report is at most 256 KiB, a batch of
    // live records 1 MiB): no peer makes it hold one of the 1 GiB Zenoh allows.
    args.zenoh.max_message_size = Some(MAX_MESSAGE_BYTES);
    let rt = runtime()?;
    let result = rt.block_on(async {
        let session = args.zenoh.open().await?;
        let sink = archive.clone().map(|a| a as Arc<dyn Sink>);
        let shared = collect::run(session.clone(), options, sink, shutdown_signal()).await?;
        let stats = Some(shared.index().query(&StatsFilter::default()));
        if let Some(archive) = &archive {
            let files = tokio::task::block_in_place(|| archive.finish(stats.clone()))?;
            for f in files {
                tracing::info!("archive file {}", f.display());
            }
        }
        tracing::info!(
            "stopping with {} runs collected",
            stats.map_or(0, |s| s.runs)
        );
        let _ = session.close().await;
        anyhow::Ok(())
    });
    // A query still computing on a blocking thread is not waited for: the archive is
    // finished, and a stop is obeyed within a second whatever a client asked.
    rt.shutdown_timeout(std::time::Duration::from_secs(1));
    result?;
    Ok(ExitCode::SUCCESS)
}

/// Reads back the reports and conflicting reports of earlier sessions in `dir`, recovering
/// unfinished files first.
fn load_archive(dir: &Path) -> anyhow::Result<(Vec<RunReport>, Vec<RunReport>)> {
    let (mut reports, mut conflicts) = (Vec::new(), Vec::new());
    for file in archive::files_in(dir)? {
        if !archive::is_finished(&file)? {
            let r = archive::recover(&file)?;
            tracing::warn!(
                "{} was left unfinished: recovered {} messages ({})",
                file.display(),
                r.messages,
                r.damage.unwrap_or_default()
            );
        }
        let contents = archive::read_archive(&file)?;
        if let Some(e) = contents.error {
            tracing::warn!(
                "{}: {} damaged parts: {e}; the runs in them are not read back (their agents \
                 offer those still in their spools again)",
                file.display(),
                contents.damaged
            );
        }
        reports.extend(contents.reports);
        conflicts.extend(contents.conflicts);
    }
    Ok((reports, conflicts))
}

/// `fleet-aggregator report`: the statistics of archived sessions, offline.
/// `fleet-aggregator export`: the archives' runs and live records into files.
fn export(args: ExportArgs) -> anyhow::Result<ExitCode> {
    use fleet_aggregator::export;
    use fleet_aggregator::parquet::{self, Rows};
    if args.runs.is_none() && args.records.is_none() && args.people.is_none() {
        anyhow::bail!("nothing to export: give --runs FILE, --records FILE, --people FILE");
    }
    let outputs = [
        ("--runs", &args.runs),
        ("--records", &args.records),
        ("--people", &args.people),
    ];
    let has_extension = |path: &Path, ext: &str| path.extension().is_some_and(|e| e == ext);
    let partition_by: Option<Vec<String>> = args.partition_by.as_deref().map(|list| {
        list.split(',')
            .map(|f| f.trim().to_owned())
            .filter(|f| !f.is_empty())
            .collect()
    });
    // A bad --partition-by is said before the archives are read.
    if let Some(by) = &partition_by {
        if by.is_empty() {
            anyhow::bail!("--partition-by: no field given");
        }
        if let Some(dup) = by.iter().enumerate().find(|(i, f)| by[..*i].contains(f)) {
            anyhow::bail!("--partition-by: {} is given twice", dup.1);
        }
        for (flag, path) in outputs {
            let Some(path) = path else { continue };
            if has_extension(path, "csv") || has_extension(path, "jsonl") {
                anyhow::bail!(
                    "--partition-by writes folders of Parquet files: {flag} {} is CSV or JSON \
                     Lines; name a folder",
                    path.display()
                );
            }
            parquet::check_new_folder(path).context(flag)?;
        }
        let none: [RunReport; 0] = [];
        let checks = [
            (&args.runs, Rows::Runs(&none)),
            (
                &args.records,
                Rows::Records {
                    records: &[],
                    runs: &none,
                },
            ),
            (
                &args.people,
                Rows::People {
                    records: &[],
                    runs: &none,
                },
            ),
        ];
        for (path, rows) in checks {
            if path.is_some() {
                rows.check_partition(by).context("--partition-by")?;
            }
        }
    }
    let (contents, damaged) = archived(&args.archives)?;
    let (reports, records) = (contents.reports, contents.records);
    type Writer = std::io::BufWriter<std::fs::File>;
    type Write<T> = fn(&[T], Writer) -> Result<(), export::ExportError>;
    // One output: a partitioned folder, or a file: Parquet if its name ends in .parquet,
    // JSON Lines if .jsonl, else CSV. Where it went, in words.
    fn write<T>(
        path: &Path,
        by: Option<&[String]>,
        rows: Rows,
        all: &[T],
        jsonl: Write<T>,
        csv: Write<T>,
    ) -> anyhow::Result<String> {
        if let Some(by) = by {
            let files = parquet::write_hive(&rows, path, by)
                .with_context(|| format!("cannot write {}", path.display()))?;
            let s = if files.len() == 1 { "" } else { "s" };
            return Ok(format!("{} ({} file{s})", path.display(), files.len()));
        }
        let out = std::fs::File::create(path)
            .map(std::io::BufWriter::new)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let ext = |e: &str| path.extension().is_some_and(|x| x == e);
        if ext("parquet") {
            parquet::write_parquet(&rows, out)
        } else if ext("jsonl") {
            jsonl(all, out)
        } else {
            csv(all, out)
        }
        .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path.display().to_string())
    }
    let by = partition_by.as_deref();
    if let Some(path) = &args.runs {
        let rows = Rows::Runs(&reports);
        let to = write(
            path,
            by,
            rows,
            &reports,
            export::runs_jsonl,
            export::runs_csv,
        )?;
        eprintln!("{} runs written to {to}", reports.len());
    }
    if let Some(path) = &args.records {
        let rows = Rows::Records {
            records: &records,
            runs: &reports,
        };
        let to = write(
            path,
            by,
            rows,
            &records,
            export::records_jsonl,
            export::records_csv,
        )?;
        eprintln!("{} live records written to {to}", records.len());
    }
    if let Some(path) = &args.people {
        let rows = Rows::People {
            records: &records,
            runs: &reports,
        };
        let to = write(
            path,
            by,
            rows,
            &records,
            export::people_jsonl,
            export::people_csv,
        )?;
        let n: usize = records.iter().map(|l| l.record.people.len()).sum();
        eprintln!("{n} people at live records written to {to}");
    }
    Ok(if damaged {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn report(args: ReportArgs) -> anyhow::Result<ExitCode> {
    // A bad list of metrics is said before the archives are read.
    let metrics = metric_list(&args.metrics)?;
    let (contents, damaged) = archived(&args.archives)?;
    let (mut reports, records) = (contents.reports, contents.records);
    if args.live {
        reports = live_runs(&args.live_args, &StatsFilter::default())?;
    }
    let mut notes = Vec::new();
    let mut skipped_any = false;
    if let Some(d_safe) = args.d_safe {
        let skipped = reevaluate(&mut reports, &records, d_safe)?;
        if !skipped.is_empty() {
            skipped_any = true;
            let note = skipped_note(&skipped);
            eprintln!("fleet-aggregator: {note}");
            notes.push(note);
        }
    }
    if damaged {
        notes.push(
            "some archive files are damaged: the runs in their damaged parts are missing \
             (fleet-aggregator says where on stderr)"
                .to_owned(),
        );
    }
    let filter = StatsFilter {
        runs: args.runs.read(),
        ..StatsFilter::default()
    };
    let known = Known::of_reports(&reports);
    let mut unmatched: Vec<String> = args
        .baseline
        .as_deref()
        .and_then(|b| matching::unknown_baseline(b, &known))
        .into_iter()
        .collect();
    let maps = load_maps(args.maps.as_deref(), &reports);
    if let Some(dir) = &args.maps {
        unmatched.extend(maps_missing(dir, &known, &maps));
    }
    let warned = warn_all(&unmatched);
    notes.extend(unmatched);
    let stats = FleetStats::from_reports(&filter, &reports);
    match &args.group_by {
        Some(fields) => {
            let fields = GroupField::parse_list(fields).context("bad --group-by")?;
            let grouped = GroupedStats::from_reports(&filter, &fields, &reports);
            print!(
                "{}",
                grouped_table(args.format, &grouped, metrics.as_deref())
            );
        }
        None => print!("{}", render(args.format, &stats)),
    }
    if matches!(args.format, StatsFormat::Table | StatsFormat::Markdown) {
        for note in &notes {
            println!("{}", fleet_edge::format::visible(note));
        }
    }
    if let Some(path) = &args.html {
        let query = CompareQuery {
            filter: filter.clone(),
            baseline: args.baseline.clone(),
            seed: fleet_aggregator::compare::DEFAULT_SEED,
            family: args.family.family(),
            ..CompareQuery::default()
        };
        let comparison = fleet_aggregator::compare::compare(&query, &reports);
        let html = fleet_aggregator::html::render(&fleet_aggregator::html::ReportInput {
            title: "fleet-eval report",
            reports: &reports,
            records: &records,
            maps: &maps,
            stats: &stats,
            comparison: &comparison,
            notes: &notes,
            // The aggregators that archived the runs, from the archive files' session records
            // (a file that cannot be read was said above; it is left out here).
            settings: &{
                let mut names = std::collections::BTreeSet::new();
                for path in &args.archives {
                    let files = if path.is_dir() {
                        archive::files_in(path).unwrap_or_default()
                    } else {
                        vec![path.clone()]
                    };
                    for file in files {
                        let Ok(meta) = archive::read_metadata(&file) else {
                            continue;
                        };
                        if let Some(session) = meta.get(fleet_proto::archive::SESSION) {
                            if let Some(name) = session.get("aggregator") {
                                names.insert(match session.get("version") {
                                    Some(v) => format!("{name} (fleet-aggregator {v})"),
                                    None => name.clone(),
                                });
                            }
                        }
                    }
                }
                if names.is_empty() {
                    Vec::new()
                } else {
                    vec![(
                        if names.len() == 1 {
                            "aggregator"
                        } else {
                            "aggregators"
                        }
                        .to_owned(),
                        names.into_iter().collect::<Vec<_>>().join(", "),
                    )]
                }
            },
        });
        std::fs::write(path, html).with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!(
            "fleet-aggregator: HTML report written to {}",
            path.display()
        );
    }
    Ok(if damaged || skipped_any || warned {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

/// A run left out of a report, and why.
struct Skipped {
    robot: String,
    run_id: String,
    why: String,
}

/// The runs left out, in one line: how many, and each with its reason (names escaped).
fn skipped_note(skipped: &[Skipped]) -> String {
    use fleet_edge::format::visible;
    let each: Vec<String> = skipped
        .iter()
        .map(|s| format!("{}/{}: {}", visible(&s.robot), visible(&s.run_id), s.why))
        .collect();
    format!(
        "{} run{} skipped, not in the statistics: {}",
        skipped.len(),
        if skipped.len() == 1 { "" } else { "s" },
        each.join("; ")
    )
}

/// Warnings for `--maps DIR`: a folder that is not there, and the runs' maps it does not hold
/// (with the maps it was looked for as).
fn maps_missing(
    dir: &Path,
    known: &Known,
    maps: &std::collections::BTreeMap<String, fleet_core::map::OccupancyGrid>,
) -> Vec<String> {
    if !dir.is_dir() {
        return vec![format!(
            "--maps {}: no such folder; the runs' maps are drawn without their images",
            dir.display()
        )];
    }
    let missing: Vec<String> = known
        .maps
        .iter()
        .filter(|m| m.as_str() != fleet_proto::report::UNKNOWN_TASK && !maps.contains_key(*m))
        .map(|m| fleet_edge::format::visible(m).into_owned())
        .collect();
    if missing.is_empty() {
        return Vec::new();
    }
    vec![format!(
        "--maps {}: no <map>/map.yaml or <map>.yaml for {} of the runs' maps ({}); they are \
         drawn without their images",
        dir.display(),
        missing.len(),
        missing.join(", ")
    )]
}

/// The grids of the reports' maps found in `dir` (`<dir>/<map>/map.yaml` or
/// `<dir>/<map>.yaml`, [`fleet_aggregator::maps`]); a map that does not load is left out with a
/// warning.
fn load_maps(
    dir: Option<&Path>,
    reports: &[RunReport],
) -> std::collections::BTreeMap<String, fleet_core::map::OccupancyGrid> {
    let mut maps = std::collections::BTreeMap::new();
    let Some(dir) = dir else {
        return maps;
    };
    let names: std::collections::BTreeSet<&str> =
        reports.iter().filter_map(|r| r.map.as_deref()).collect();
    for name in names {
        match fleet_aggregator::maps::load(dir, name) {
            Some(Ok(grid)) => {
                maps.insert(name.to_owned(), grid);
            }
            Some(Err(e)) => eprintln!("fleet-aggregator: map {name}: {e}"),
            None => {}
        }
    }
    maps
}

/// `--metrics`, parsed ([`AnyMetric::parse_list`]).
fn metric_list(list: &Option<String>) -> anyhow::Result<Option<Vec<AnyMetric>>> {
    list.as_deref()
        .map(|l| {
            AnyMetric::parse_list(l)
                .map_err(anyhow::Error::msg)
                .context("bad --metrics")
        })
        .transpose()
}

/// Grouped statistics in `format`, with only `metrics` when given.
fn grouped_table(
    format: StatsFormat,
    stats: &GroupedStats,
    metrics: Option<&[AnyMetric]>,
) -> String {
    match metrics {
        Some(metrics) => table::render_grouped_metrics(format, stats, metrics),
        None => table::render_grouped(format, stats),
    }
}

/// Recomputes each run's metrics from its archived live records with `d_safe`, through the
/// metrics engine the agents run. A run without archived records keeps nothing it cannot
/// back: its metrics are dropped to absent. A run whose own settings the engine refuses (a
/// robot radius of 0, say) is taken out of `reports` and returned with the reason: one bad
/// run never stops the others' re-evaluation. A bad `d_safe` is an error.
fn reevaluate(
    reports: &mut Vec<RunReport>,
    records: &[archive::LiveRecord],
    d_safe: f64,
) -> anyhow::Result<Vec<Skipped>> {
    use std::collections::BTreeMap;
    fleet_core::metrics::MetricsEngine::new(d_safe).context("--d-safe")?;
    let mut by_run: BTreeMap<(&str, &str), Vec<&archive::LiveRecord>> = BTreeMap::new();
    for r in records {
        by_run
            .entry((r.robot.as_str(), r.run_id.as_str()))
            .or_default()
            .push(r);
    }
    let mut skipped = Vec::new();
    let mut keep = vec![true; reports.len()];
    for (report, keep) in reports.iter_mut().zip(&mut keep) {
        let radius = report
            .robot_radius
            .unwrap_or(fleet_core::runs::TrackerConfig::new("", "").robot_radius);
        let person_radius = report
            .person_radius
            .unwrap_or(fleet_core::social::DEFAULT_PERSON_RADIUS);
        let engine = fleet_core::metrics::MetricsEngine::with_robot_radius(d_safe, radius)
            .and_then(|mut e| e.set_person_radius(person_radius).map(|()| e));
        let mut engine = match engine {
            Ok(engine) => engine,
            Err(e) => {
                skipped.push(Skipped {
                    robot: report.robot.clone(),
                    run_id: report.run_id.clone(),
                    why: format!("cannot be re-evaluated: {e}"),
                });
                *keep = false;
                continue;
            }
        };
        let mut run = by_run
            .remove(&(report.robot.as_str(), report.run_id.as_str()))
            .unwrap_or_default();
        run.sort_by(|a, b| a.record.t.total_cmp(&b.record.t));
        run.dedup_by(|a, b| a.record.t == b.record.t);
        for r in run {
            let _ = engine.push(&r.record);
        }
        report.metrics = engine.metrics();
        report.extra_metrics = engine.extra_metrics();
        fleet_core::metrics::complete_extra(
            &mut report.extra_metrics,
            report.reference_length,
            report
                .reference_speed
                .unwrap_or(fleet_core::runs::DEFAULT_REFERENCE_SPEED),
            report.outcome == fleet_proto::report::Outcome::Reached,
            report.metrics.travel_time,
        );
        report.d_safe = d_safe;
    }
    let mut keep = keep.into_iter();
    reports.retain(|_| keep.next().unwrap_or(true));
    Ok(skipped)
}

/// Asks `<prefix>/stats` of every aggregator and prints the statistics; several aggregators'
/// runs are merged ([`client::fleet_stats`]), and the merge says what it did on stderr.
fn stats(args: StatsArgs) -> anyhow::Result<ExitCode> {
    let filter = args.filter.filter()?;
    // A bad list of metrics is said before anything is asked.
    let metrics = metric_list(&args.metrics)?;
    let timeout = Duration::from_secs_f64(args.live.timeout.max(0.1));
    if let Some(group_by) = &args.group_by {
        let query = StatsQuery {
            filter,
            group_by: Some(GroupField::parse_list(group_by).context("bad --group-by")?),
        };
        let query = &query;
        let served = ask_live(&args.live, |session, prefix| async move {
            client::fleet_grouped(&session, &prefix, query, timeout).await
        })?;
        eprintln!("{}", served.how());
        check_filter_live(&args.live, &query.filter);
        print!(
            "{}",
            grouped_table(args.format, served.answer(), metrics.as_deref())
        );
        return Ok(matched(&query.filter, served.answer().runs));
    }
    let filter = &filter;
    let answer = ask_live(&args.live, |session, prefix| async move {
        client::fleet_stats(&session, &prefix, filter, timeout).await
    })?;
    match &answer {
        client::Answer::Merged(merged) => eprintln!("{merged}"),
        client::Answer::One { aggregator, .. } => eprintln!(
            "answered by aggregator {}",
            fleet_edge::format::visible(aggregator)
        ),
    }
    check_filter_live(&args.live, filter);
    print!("{}", render(args.format, answer.stats()));
    Ok(matched(filter, answer.stats().runs))
}

/// Failure, said on stderr, when `filter` selects something and `runs` is 0: nothing matched.
/// An empty fleet asked without a filter is an answer, not a failure.
fn matched(filter: &StatsFilter, runs: u64) -> ExitCode {
    if runs == 0 && !filter.is_everything() {
        eprintln!("fleet-aggregator: no run matches the filter");
        return ExitCode::FAILURE;
    }
    ExitCode::SUCCESS
}

/// Says on stderr each warning, prefixed; whether there was one.
fn warn_all(warnings: &[String]) -> bool {
    for w in warnings {
        eprintln!("fleet-aggregator: warning: {w}");
    }
    !warnings.is_empty()
}

/// The values of `filter` that no run of the running aggregators has, said on stderr with the
/// values there are ([`matching::unmatched`]); the known values asked only for the fields the
/// filter names.
fn check_filter_live(live: &LiveArgs, filter: &StatsFilter) {
    let fields = matching::named_fields(filter);
    if fields.is_empty() {
        return;
    }
    if let Some(known) = known_live(live, &fields) {
        warn_all(&matching::unmatched(filter, &known));
    }
}

/// The values the running aggregators' runs have for `fields`; `None`, said on stderr, when
/// they cannot be asked.
fn known_live(live: &LiveArgs, fields: &[GroupField]) -> Option<Known> {
    let timeout = Duration::from_secs_f64(live.timeout.max(0.1));
    match ask_live(live, |session, prefix| async move {
        client::fleet_known(&session, &prefix, fields, timeout).await
    }) {
        Ok(known) => Some(known),
        Err(e) => {
            eprintln!("fleet-aggregator: cannot list the runs' known values: {e:#}");
            None
        }
    }
}

/// Opens a session to the running aggregators and asks them (`ask` takes the session and the
/// prefix); an incomplete merge says to wait longer.
fn ask_live<T, F>(
    live: &LiveArgs,
    ask: impl FnOnce(zenoh::Session, String) -> F,
) -> anyhow::Result<T>
where
    F: std::future::Future<Output = Result<T, client::ClientError>>,
{
    runtime()?.block_on(async {
        let session = live.zenoh.open().await?;
        let answer = ask(session.clone(), live.prefix.clone()).await;
        let _ = session.close().await;
        match answer {
            Err(e @ client::ClientError::Incomplete { .. }) => {
                anyhow::bail!("{e}; try a longer --timeout")
            }
            answer => anyhow::Ok(answer?),
        }
    })
}

/// The distinct runs of the running aggregators under `filter`.
fn live_runs(live: &LiveArgs, filter: &StatsFilter) -> anyhow::Result<Vec<RunReport>> {
    let timeout = Duration::from_secs_f64(live.timeout.max(0.1));
    ask_live(live, |session, prefix| async move {
        client::fleet_runs(&session, &prefix, filter, timeout).await
    })
}

/// The reports of archive files and folders, and whether one was damaged. Every file is read
/// whole but for its damaged parts ([`archive::read_archive`]); each damage is said on stderr
/// with its file and byte offset, then one warning line counts them.
fn archived(paths: &[PathBuf]) -> anyhow::Result<(archive::ArchiveContents, bool)> {
    let mut files = Vec::new();
    for path in paths {
        if path.is_dir() {
            files.extend(archive::files_in(path)?);
        } else {
            files.push(path.clone());
        }
    }
    let mut all = archive::ArchiveContents::default();
    let (mut damaged_files, mut damages) = (0, 0);
    for file in &files {
        let c = archive::read_archive(file)?;
        if let Some(e) = c.error {
            eprintln!("fleet-aggregator: {}: damaged: {e}", file.display());
            damaged_files += 1;
            damages += c.damaged;
        }
        all.reports.extend(c.reports);
        all.records.extend(c.records);
    }
    if damaged_files > 0 {
        eprintln!(
            "fleet-aggregator: warning: {damages} damaged parts in {damaged_files} of {} archive \
             files; the runs and live records in them are missing from this output",
            files.len()
        );
    }
    Ok((all, damaged_files > 0))
}

/// `fleet-aggregator compare`: the paired comparison, live or of archives.
fn compare(args: CompareArgs) -> anyhow::Result<ExitCode> {
    use fleet_aggregator::compare::{CompareError, MAX_METRICS};
    let mut metrics = Vec::new();
    for name in fleet_proto::stats::list_items(args.metrics.iter().map(String::as_str)) {
        let m = fleet_proto::metrics::AnyMetric::from_name(&name)
            .ok_or(CompareError::UnknownMetric(name))?;
        if !metrics.contains(&m) {
            metrics.push(m);
        }
    }
    if metrics.len() > MAX_METRICS {
        return Err(CompareError::TooManyMetrics.into());
    }
    let query = CompareQuery {
        filter: args.filter.filter()?,
        baseline: args.baseline.clone(),
        metrics,
        seed: args.seed,
        family: args.family.family(),
    };
    let mut fields = matching::named_fields(&query.filter);
    if query.baseline.is_some() && !fields.contains(&GroupField::Planner) {
        fields.push(GroupField::Planner);
    }
    let (comparison, damaged, known) = if args.archives.is_empty() {
        let timeout = Duration::from_secs_f64(args.live.timeout.max(0.1));
        let query = &query;
        let served = ask_live(&args.live, |session, prefix| async move {
            client::fleet_compare(&session, &prefix, query, timeout).await
        })?;
        eprintln!("{}", served.how());
        let known = (!fields.is_empty())
            .then(|| known_live(&args.live, &fields))
            .flatten();
        (served.into_answer(), false, known)
    } else {
        let (c, damaged) = archived(&args.archives)?;
        (
            fleet_aggregator::compare::compare(&query, &c.reports),
            damaged,
            Some(Known::of_reports(&c.reports)),
        )
    };
    let mut unmatched = Vec::new();
    if let Some(known) = &known {
        unmatched = matching::unmatched(&query.filter, known);
        if let Some(b) = &query.baseline {
            unmatched.extend(matching::unknown_baseline(b, known));
        }
    }
    let warned = warn_all(&unmatched);
    print!("{}", table::render_comparison(args.format, &comparison));
    let nothing = comparison.metrics.is_empty() && comparison.success.is_empty();
    if nothing && !warned {
        eprintln!(
            "fleet-aggregator: nothing compared: {} runs selected, no planner paired with the \
             baseline",
            comparison.runs
        );
    }
    Ok(if damaged || nothing || (warned && comparison.runs == 0) {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn main() -> ExitCode {
    init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(*args),
        Command::Stats(args) => stats(*args),
        Command::Report(args) => report(*args),
        Command::Compare(args) => compare(*args),
        Command::Export(args) => export(*args),
        Command::Recover { file } => recover(&file),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fleet-aggregator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `fleet-aggregator recover`: the file's folder locked first, so that an aggregator's live file
/// is never rewritten under it.
fn recover(file: &Path) -> anyhow::Result<ExitCode> {
    let dir = file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let _lock = archive::lock_folder(dir)?;
    archive::recover(file)
        .map(|r| {
            println!(
                "{}: {} messages kept{}",
                file.display(),
                r.messages,
                r.damage
                    .map(|d| format!(" (damage: {d})"))
                    .unwrap_or_default()
            );
            ExitCode::SUCCESS
        })
        .map_err(anyhow::Error::from)
}

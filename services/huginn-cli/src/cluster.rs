//! The client side of a cluster: `huginn submit`, `status`, `watch`, `cancel`, `jobs`,
//! `dead` and `retry`, over the coordinator's Jobs service.

use crate::block_on;
use crate::manifest;
use crate::mine::ParameterArgs;
use anyhow::{Context, bail};
use clap::Args;
use huginn_proto::v1 as pb;
use indicatif::{ProgressBar, ProgressStyle};
use pb::jobs_client::JobsClient;
use std::future::Future;
use std::path::PathBuf;

/// Videos per Submit or AppendVideos call.
const CHUNK: usize = 10_000;

/// How to reach the coordinator.
#[derive(Debug, Clone, Args)]
pub struct Remote {
    /// The coordinator's address (https:// for TLS).
    #[arg(long, env = "HUGINN_COORDINATOR", default_value = "http://127.0.0.1:50051")]
    pub coordinator: String,
    /// The client token, if the coordinator requires one.
    #[arg(long, env = "HUGINN_CLIENT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A CA certificate (PEM) to trust for https://, besides the system's roots.
    #[arg(long, env = "HUGINN_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
}

type Client = JobsClient<huginn_proto::client::Authorized>;

impl Remote {
    async fn connect(&self) -> anyhow::Result<Client> {
        use huginn_proto::client::{BearerToken, endpoint};
        let channel = endpoint(&self.coordinator, self.ca_cert.as_deref())
            .map_err(anyhow::Error::msg)?
            .connect_timeout(std::time::Duration::from_secs(10))
            .connect()
            .await
            .with_context(|| format!("cannot reach the coordinator at {}", self.coordinator))?;
        let token = BearerToken::new(self.token.as_deref(), "client").map_err(anyhow::Error::msg)?;
        Ok(JobsClient::with_interceptor(channel, token)
            .max_decoding_message_size(64 * 1024 * 1024)
            .max_encoding_message_size(64 * 1024 * 1024))
    }
}

/// "1 video", "2 videos".
fn videos(n: u64) -> String {
    format!("{n} video{}", if n == 1 { "" } else { "s" })
}

/// `--priority`, checked before connecting, by the range the coordinator takes.
fn priority(text: &str) -> Result<i32, String> {
    use huginn_core::lease::{MAX_PRIORITY, MIN_PRIORITY};
    match text.parse::<i32>() {
        Ok(p) if (MIN_PRIORITY..=MAX_PRIORITY).contains(&p) => Ok(p),
        Ok(_) => Err(format!("must be {MIN_PRIORITY} (last) to {MAX_PRIORITY} (first)")),
        Err(e) => Err(e.to_string()),
    }
}

/// A job id as the coordinator gives them: 1 or more. Why: in the API 0 means "no job", so
/// `dead --job 0` would list every job's dead videos.
fn job_id(text: &str) -> Result<i64, String> {
    match text.parse::<i64>() {
        Ok(id) if id >= 1 => Ok(id),
        Ok(_) => Err("job ids start at 1".to_owned()),
        Err(e) => Err(e.to_string()),
    }
}

/// A failed RPC, said plainly: what was being done, then the status as
/// [`huginn_service::status_line`] says it.
fn rpc(what: &str, status: tonic::Status) -> anyhow::Error {
    let said = huginn_service::status_line(&status);
    // "job 7: job 7 does not exist" says the job twice.
    if said.starts_with(&format!("{what} ")) {
        anyhow::anyhow!("{said}")
    } else {
        anyhow::anyhow!("{what}: {said}")
    }
}

#[derive(Debug, Args)]
pub struct SubmitArgs {
    /// Video files, http(s):// or file:// URLs, YouTube ids (or youtube:ID), and manifests
    /// (.csv, .jsonl, .parquet with the 360-1M metadata columns).
    #[arg(required = true)]
    pub sources: Vec<String>,
    #[command(flatten)]
    pub remote: Remote,
    /// Makes the submit safe to repeat: the same key returns the first job, adding only the
    /// videos it lacks (a repeat with other settings or priority is refused).
    #[arg(long)]
    pub key: Option<String>,
    /// -100 (last) to 100 (first).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true, value_parser = priority)]
    pub priority: i32,
    #[command(flatten)]
    pub parameters: ParameterArgs,
    /// Follow the job until it finishes.
    #[arg(long)]
    pub watch: bool,
    /// Print the outcome as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn submit(args: &SubmitArgs) -> anyhow::Result<()> {
    let gathered = manifest::gather(&args.sources)?;
    let dropped: Vec<String> = gathered.dropped.iter().map(|(why, n)| format!("{n}: {why}")).collect();
    if gathered.videos.is_empty() {
        bail!(
            "nothing to submit: every row was dropped ({})",
            if dropped.is_empty() {
                "no videos".into()
            } else {
                dropped.join("; ")
            }
        );
    }
    // Validated here, with the errors of `huginn mine`, and sent whole: the job's parameter
    // set is exactly what its workers run with.
    let parameters = args.parameters.config()?.parameters();
    let job_id = block_on(async {
        let mut client = args.remote.connect().await?;
        let mut chunks = gathered.videos.chunks(CHUNK);
        let first = client
            .submit(pb::SubmitRequest {
                idempotency_key: args.key.clone().unwrap_or_default(),
                videos: chunks.next().unwrap_or_default().to_vec(),
                parameters_json: parameters.to_string(),
                priority: args.priority,
            })
            .await
            .map_err(|s| rpc("submit", s))?
            .into_inner();
        let (mut added, mut known) = (first.videos_added, first.videos_known);
        // Also where the key named a job already: a repeat of a submit cut off part-way sends
        // the rest, and the job takes only what it lacks.
        for chunk in chunks {
            let r = client
                .append_videos(pb::AppendVideosRequest {
                    job_id: first.job_id,
                    videos: chunk.to_vec(),
                })
                .await
                .map_err(|s| {
                    let sent = format!(
                        "adding videos to job {} (it holds the parts sent before this one)",
                        first.job_id
                    );
                    rpc(&sent, s)
                })?
                .into_inner();
            added += r.videos_added;
            known += r.videos_known;
        }
        if args.json {
            println!(
                "{}",
                serde_json::json!({
                    "job_id": first.job_id, "created": first.created, "videos_added": added,
                    "videos_known": known, "dropped": gathered.dropped,
                })
            );
        } else if first.created {
            println!(
                "job {}: {} submitted{}",
                first.job_id,
                videos(added),
                if known > 0 {
                    format!(" ({known} already known, left as they were)")
                } else {
                    String::new()
                }
            );
        } else if added == 0 {
            println!(
                "job {} already exists for key {:?}: nothing new submitted",
                first.job_id,
                args.key.as_deref().unwrap_or_default()
            );
        } else {
            println!(
                "job {} already exists for key {:?}: {} it lacked added ({known} it or another job had)",
                first.job_id,
                args.key.as_deref().unwrap_or_default(),
                videos(added)
            );
        }
        anyhow::Ok(first.job_id)
    })??;
    if !dropped.is_empty() && !args.json {
        eprintln!("dropped {} rows: {}", gathered.dropped_total(), dropped.join("; "));
    }
    if args.watch {
        return watch_job(&args.remote, job_id);
    }
    Ok(())
}

#[derive(Debug, Args)]
pub struct JobArgs {
    /// The job's id (as `huginn submit` printed it).
    #[arg(value_parser = job_id, allow_negative_numbers = true)]
    pub job: i64,
    #[command(flatten)]
    pub remote: Remote,
    /// Print the job as JSON.
    #[arg(long)]
    pub json: bool,
}

fn state_name(state: i32) -> &'static str {
    match pb::JobState::try_from(state) {
        Ok(pb::JobState::Active) => "active",
        Ok(pb::JobState::Finished) => "finished",
        Ok(pb::JobState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

/// A job as JSON (what `status --json` and `jobs --json` print).
pub fn job_json(job: &pb::Job) -> serde_json::Value {
    let v = job.videos.unwrap_or_default();
    let p = job.in_flight.unwrap_or_default();
    serde_json::json!({
        "job_id": job.job_id,
        "state": state_name(job.state),
        "priority": job.priority,
        "idempotency_key": job.idempotency_key,
        "created_unix_ms": job.created_unix_ms,
        "videos": {
            "total": v.total, "queued": v.queued, "leased": v.leased, "done": v.done,
            "failed": v.failed, "dead": v.dead, "cancelled": v.cancelled,
        },
        "in_flight": {
            "frames_decoded": p.frames_decoded, "pairs_evaluated": p.pairs_evaluated, "pairs_kept": p.pairs_kept,
        },
        "pairs_stored": job.pairs_stored,
    })
}

fn job_text(job: &pb::Job) -> String {
    let v = job.videos.unwrap_or_default();
    let p = job.in_flight.unwrap_or_default();
    format!(
        "job {}: {} (priority {})\n  videos: {} total, {} queued, {} leased, {} done, {} failed, {} dead, {} cancelled\n  in flight: {} frames decoded, {} pairs evaluated, {} kept\n  stored: {} pairs",
        job.job_id,
        state_name(job.state),
        job.priority,
        v.total,
        v.queued,
        v.leased,
        v.done,
        v.failed,
        v.dead,
        v.cancelled,
        p.frames_decoded,
        p.pairs_evaluated,
        p.pairs_kept,
        job.pairs_stored
    )
}

pub fn status(args: &JobArgs) -> anyhow::Result<()> {
    show_job(args, "job", |mut client, job_id| async move {
        client.get(pb::GetJobRequest { job_id }).await
    })
}

/// Calls one job RPC and prints the job it answers, as text or JSON.
fn show_job<F, Fut>(args: &JobArgs, what: &str, call: F) -> anyhow::Result<()>
where
    F: FnOnce(Client, i64) -> Fut,
    Fut: Future<Output = Result<tonic::Response<pb::Job>, tonic::Status>>,
{
    block_on(async {
        let client = args.remote.connect().await?;
        let job = call(client, args.job)
            .await
            .map_err(|s| rpc(&format!("{what} {}", args.job), s))?
            .into_inner();
        if args.json {
            println!("{}", job_json(&job));
        } else {
            println!("{}", job_text(&job));
        }
        anyhow::Ok(())
    })?
}

#[derive(Debug, Args)]
pub struct WatchArgs {
    /// The job's id.
    #[arg(value_parser = job_id, allow_negative_numbers = true)]
    pub job: i64,
    #[command(flatten)]
    pub remote: Remote,
}

pub fn watch(args: &WatchArgs) -> anyhow::Result<()> {
    watch_job(&args.remote, args.job)
}

/// A progress bar over the job's videos until it finishes; an error if any video failed.
fn watch_job(remote: &Remote, job_id: i64) -> anyhow::Result<()> {
    let last = block_on(async {
        let mut stream = remote
            .connect()
            .await?
            .watch(pb::WatchJobRequest { job_id })
            .await
            .map_err(|s| rpc(&format!("job {job_id}"), s))?
            .into_inner();
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template("job {prefix} [{bar:30}] {pos}/{len} videos {msg} {elapsed_precise}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_prefix(job_id.to_string());
        let mut last = None;
        while let Some(job) = stream
            .message()
            .await
            .map_err(|s| rpc(&format!("watching job {job_id}"), s))?
        {
            let v = job.videos.unwrap_or_default();
            let p = job.in_flight.unwrap_or_default();
            bar.set_length(v.total);
            bar.set_position(v.done + v.failed + v.dead + v.cancelled);
            bar.set_message(format!(
                "({} leased, {} frames, {} pairs kept in flight)",
                v.leased, p.frames_decoded, p.pairs_kept
            ));
            last = Some(job);
        }
        bar.finish_and_clear();
        anyhow::Ok(last)
    })??;
    let job = last.context("the coordinator closed the watch without a word")?;
    println!("{}", job_text(&job));
    let v = job.videos.unwrap_or_default();
    if v.dead + v.failed > 0 {
        bail!(
            "job {job_id} finished with {} dead or failed videos: see `huginn dead --job {job_id}`",
            v.dead + v.failed
        );
    }
    Ok(())
}

pub fn cancel(args: &JobArgs) -> anyhow::Result<()> {
    show_job(args, "cancelling job", |mut client, job_id| async move {
        client.cancel(pb::CancelJobRequest { job_id }).await
    })
}

#[derive(Debug, Args)]
pub struct JobsArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Most jobs to show, newest first.
    #[arg(long, default_value_t = 20, value_parser = huginn_service::at_least_one::<u32>)]
    pub limit: u32,
    #[arg(long)]
    pub json: bool,
}

pub fn jobs(args: &JobsArgs) -> anyhow::Result<()> {
    block_on(async {
        let mut client = args.remote.connect().await?;
        let mut shown = 0;
        let mut token = String::new();
        while shown < args.limit {
            let page = client
                .list(pb::ListJobsRequest {
                    page_size: (args.limit - shown).min(1000),
                    page_token: token.clone(),
                })
                .await
                .map_err(|s| rpc("listing jobs", s))?
                .into_inner();
            for job in &page.jobs {
                if args.json {
                    println!("{}", job_json(job));
                } else {
                    let v = job.videos.unwrap_or_default();
                    println!(
                        "{:>8}  {:<9}  {:>6}/{:<6} done  {:>4} dead/failed  {:>9} pairs",
                        job.job_id,
                        state_name(job.state),
                        v.done,
                        v.total,
                        v.dead + v.failed,
                        job.pairs_stored
                    );
                }
            }
            shown += page.jobs.len() as u32;
            if page.next_page_token.is_empty() {
                break;
            }
            token = page.next_page_token;
        }
        anyhow::Ok(())
    })?
}

#[derive(Debug, Args)]
pub struct DeadArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Only this job's videos.
    #[arg(long, value_parser = job_id, allow_negative_numbers = true)]
    pub job: Option<i64>,
    /// Most dead videos to show (the coordinator gives at most 10,000 at once).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub limit: u32,
    #[arg(long)]
    pub json: bool,
}

pub fn dead(args: &DeadArgs) -> anyhow::Result<()> {
    block_on(async {
        let videos = args
            .remote
            .connect()
            .await?
            .list_dead(pb::ListDeadRequest {
                job_id: args.job.unwrap_or(0),
                limit: args.limit,
            })
            .await
            .map_err(|s| rpc("listing dead letters", s))?
            .into_inner()
            .videos;
        for v in &videos {
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "video_id": v.video_id, "job_id": v.job_id, "state": v.state,
                        "attempts": v.attempts, "last_error": v.last_error,
                    })
                );
            } else {
                println!(
                    "{}  job {}  {} after {} attempts: {}",
                    v.video_id, v.job_id, v.state, v.attempts, v.last_error
                );
            }
        }
        if videos.is_empty() && !args.json {
            println!("no dead or failed videos");
        }
        anyhow::Ok(())
    })?
}

#[derive(Debug, Args)]
pub struct RetryArgs {
    /// Videos to retry (or --job, or --all).
    pub videos: Vec<String>,
    #[command(flatten)]
    pub remote: Remote,
    /// Every dead or failed video of this job.
    #[arg(long, conflicts_with = "videos", value_parser = job_id, allow_negative_numbers = true)]
    pub job: Option<i64>,
    /// Every dead or failed video.
    #[arg(long, conflicts_with_all = ["videos", "job"])]
    pub all: bool,
}

pub fn retry(args: &RetryArgs) -> anyhow::Result<()> {
    if args.videos.is_empty() && args.job.is_none() && !args.all {
        bail!("name the videos to retry, or --job JOB, or --all");
    }
    block_on(async {
        let r = args
            .remote
            .connect()
            .await?
            .retry(pb::RetryRequest {
                video_ids: args.videos.clone(),
                job_id: args.job.unwrap_or(0),
                all: args.all,
            })
            .await
            .map_err(|s| rpc("retry", s))?
            .into_inner();
        // Named videos that were not queued again are said to be, so that "0 videos" is not
        // the whole answer to `retry done.mp4`.
        let left: Vec<&str> = args
            .videos
            .iter()
            .filter(|id| !r.requeued_ids.contains(id))
            .map(String::as_str)
            .collect();
        if left.is_empty() {
            println!("{} queued again", videos(r.requeued));
        } else {
            println!(
                "{} queued again; left as {}, not dead or failed (or of a cancelled job): {}",
                videos(r.requeued),
                if left.len() == 1 { "it is" } else { "they are" },
                left.join(", ")
            );
        }
        anyhow::Ok(())
    })?
}

#[cfg(test)]
mod tests {
    use crate::Cli;
    use clap::Parser;

    /// A limit of 0 used to print nothing (`jobs`) or the coordinator's default (`dead`), and
    /// `dead --job 0` every job's dead videos; a limit above what the coordinator gives, or a
    /// priority outside its range, was refused only after connecting.
    #[test]
    fn values_the_coordinator_cannot_take_are_refused_by_their_flag() {
        for args in [
            ["huginn", "jobs", "--limit", "0"],
            ["huginn", "dead", "--limit", "0"],
            ["huginn", "dead", "--limit", "10001"],
        ] {
            let said = Cli::try_parse_from(args).unwrap_err().to_string();
            assert!(said.contains("--limit"), "{args:?}: {said}");
        }
        let said = Cli::try_parse_from(["huginn", "submit", "v.mp4", "--priority", "101"])
            .unwrap_err()
            .to_string();
        assert!(
            said.contains("--priority") && said.contains("-100 (last) to 100 (first)"),
            "{said}"
        );
        assert!(Cli::try_parse_from(["huginn", "submit", "v.mp4", "--priority", "-100"]).is_ok());
        for args in [
            &["huginn", "status", "0"][..],
            &["huginn", "watch", "-1"],
            &["huginn", "dead", "--job", "0"],
            &["huginn", "retry", "--job", "-3"],
        ] {
            let said = Cli::try_parse_from(args).unwrap_err().to_string();
            assert!(said.contains("job ids start at 1"), "{args:?}: {said}");
        }
        for args in [
            ["huginn", "jobs", "--limit", "1"],
            ["huginn", "dead", "--limit", "10000"],
        ] {
            assert!(Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
    }
}

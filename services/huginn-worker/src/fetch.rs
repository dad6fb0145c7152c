//! Getting a video's bytes onto this machine: `file://` paths under allow-listed roots (used
//! in place), `http(s)://` with a size cap and timeouts, and YouTube ids through `yt-dlp`.

use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why a fetch failed, and whether trying again may help.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct FetchError {
    pub message: String,
    pub retryable: bool,
}

fn permanent(message: String) -> FetchError {
    FetchError {
        message,
        retryable: false,
    }
}

fn transient(message: String) -> FetchError {
    FetchError {
        message,
        retryable: true,
    }
}

#[derive(Debug, Clone)]
pub struct FetchSettings {
    /// Roots a `file://` source must lie under (after resolving links); none means no
    /// `file://` source is accepted.
    pub allow_roots: Vec<PathBuf>,
    pub max_bytes: u64,
    pub timeout: Duration,
    pub yt_dlp: String,
}

/// A fetched video: where it is, and how many bytes came over the network.
#[derive(Debug)]
pub struct Fetched {
    pub path: PathBuf,
    pub downloaded_bytes: u64,
}

pub async fn fetch(
    source: &str,
    video_id: &str,
    scratch: &Path,
    settings: &FetchSettings,
) -> Result<Fetched, FetchError> {
    if let Some(path) = source.strip_prefix("file://") {
        return local(Path::new(path), settings).map(|path| Fetched {
            path,
            downloaded_bytes: 0,
        });
    }
    if source.starts_with("http://") || source.starts_with("https://") {
        return http(source, scratch, settings).await;
    }
    if let Some(id) = source.strip_prefix("youtube:") {
        return youtube(id, video_id, scratch, settings).await;
    }
    Err(permanent(format!(
        "source {:?} has a scheme this worker cannot fetch (file://, http(s)://, youtube:)",
        huginn_store::redacted_source(source)
    )))
}

fn local(path: &Path, settings: &FetchSettings) -> Result<PathBuf, FetchError> {
    let resolved = std::fs::canonicalize(path).map_err(|e| match e.kind() {
        // A missing file may be a mount that is not up yet on this machine.
        std::io::ErrorKind::NotFound => transient(format!("{}: no such file on this worker", path.display())),
        _ => transient(format!("{}: {e}", path.display())),
    })?;
    let allowed = settings
        .allow_roots
        .iter()
        .filter_map(|r| std::fs::canonicalize(r).ok())
        .any(|root| resolved.starts_with(root));
    if !allowed {
        return Err(permanent(format!(
            "{} is outside the roots this worker may read (HUGINN_ALLOW_ROOTS: {})",
            resolved.display(),
            if settings.allow_roots.is_empty() {
                "none set".to_string()
            } else {
                settings
                    .allow_roots
                    .iter()
                    .map(|r| r.display().to_string())
                    .collect::<Vec<_>>()
                    .join(":")
            }
        )));
    }
    Ok(resolved)
}

async fn http(url: &str, scratch: &Path, settings: &FetchSettings) -> Result<Fetched, FetchError> {
    use tokio::io::AsyncWriteExt;
    // Every message below names the URL redacted, and reqwest's errors without theirs.
    let shown = huginn_store::redacted_source(url);
    let client = reqwest::Client::builder()
        .connect_timeout(Duration::from_secs(30))
        .timeout(settings.timeout)
        .build()
        .map_err(|e| transient(format!("cannot set up an HTTP client: {e}")))?;
    let mut response = client
        .get(url)
        .send()
        .await
        .map_err(|e| transient(format!("{shown}: {}", e.without_url())))?;
    let status = response.status();
    if !status.is_success() {
        let message = format!("{shown}: HTTP {status}");
        return Err(
            if status.is_server_error() || status.as_u16() == 429 || status.as_u16() == 408 {
                transient(message)
            } else {
                permanent(message)
            },
        );
    }
    if let Some(len) = response.content_length()
        && len > settings.max_bytes
    {
        return Err(permanent(format!(
            "{shown}: {len} bytes is over this worker's limit of {} bytes",
            settings.max_bytes
        )));
    }
    let path = scratch.join("video");
    let mut file = tokio::fs::File::create(&path)
        .await
        .map_err(|e| transient(format!("{}: {e}", path.display())))?;
    let mut total = 0u64;
    while let Some(chunk) = response.chunk().await.map_err(|e| {
        transient(format!(
            "{shown}: the download broke off after {total} bytes: {}",
            e.without_url()
        ))
    })? {
        total += chunk.len() as u64;
        if total > settings.max_bytes {
            return Err(permanent(format!(
                "{shown}: more than this worker's limit of {} bytes",
                settings.max_bytes
            )));
        }
        file.write_all(&chunk)
            .await
            .map_err(|e| transient(format!("{}: {e}", path.display())))?;
    }
    file.flush()
        .await
        .map_err(|e| transient(format!("{}: {e}", path.display())))?;
    metrics::counter!("huginn_worker_fetch_bytes_total").increment(total);
    Ok(Fetched {
        path,
        downloaded_bytes: total,
    })
}

async fn youtube(id: &str, video_id: &str, scratch: &Path, settings: &FetchSettings) -> Result<Fetched, FetchError> {
    if !crate::youtube_id_ok(id) {
        return Err(permanent(format!("youtube:{id} is not a YouTube id")));
    }
    let template = scratch.join("video.%(ext)s");
    let output = tokio::process::Command::new(&settings.yt_dlp)
        // The format 360-1M's own downloader asks for.
        .args([
            "--no-playlist",
            "--quiet",
            "--no-progress",
            "-f",
            "bestvideo[ext=mp4]+bestaudio[ext=m4a]/best[ext=mp4]/best",
        ])
        .arg("--max-filesize")
        .arg(settings.max_bytes.to_string())
        .arg("-o")
        .arg(&template)
        .arg("--")
        .arg(id)
        .kill_on_drop(true)
        .output();
    let output = tokio::time::timeout(settings.timeout, output)
        .await
        .map_err(|_| transient(format!("youtube:{id}: yt-dlp took longer than {:?}", settings.timeout)))?
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => permanent(format!(
                "youtube:{id} (video {video_id}): yt-dlp is not installed on this worker ({:?} not found; pip install yt-dlp, or set HUGINN_YT_DLP)",
                settings.yt_dlp
            )),
            _ => transient(format!("youtube:{id}: cannot run yt-dlp: {e}")),
        })?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let line = stderr
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("no message");
        // Private, removed and unavailable videos will not come back.
        let gone = ["Private video", "Video unavailable", "removed", "not available"]
            .iter()
            .any(|s| line.contains(s));
        let message = format!("youtube:{id}: yt-dlp failed: {line}");
        return Err(if gone { permanent(message) } else { transient(message) });
    }
    let path = std::fs::read_dir(scratch)
        .map_err(|e| transient(format!("{}: {e}", scratch.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.file_stem().is_some_and(|s| s == "video"))
        .ok_or_else(|| transient(format!("youtube:{id}: yt-dlp wrote no file")))?;
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    metrics::counter!("huginn_worker_fetch_bytes_total").increment(bytes);
    Ok(Fetched {
        path,
        downloaded_bytes: bytes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(roots: Vec<PathBuf>) -> FetchSettings {
        FetchSettings {
            allow_roots: roots,
            max_bytes: 1 << 20,
            timeout: Duration::from_secs(5),
            yt_dlp: "definitely-not-yt-dlp".into(),
        }
    }

    #[tokio::test]
    async fn file_sources_must_lie_under_an_allowed_root() {
        let allowed = tempfile::tempdir().unwrap();
        let other = tempfile::tempdir().unwrap();
        let inside = allowed.path().join("v.mp4");
        let outside = other.path().join("v.mp4");
        std::fs::write(&inside, b"x").unwrap();
        std::fs::write(&outside, b"x").unwrap();
        let s = settings(vec![allowed.path().to_owned()]);
        let scratch = tempfile::tempdir().unwrap();
        let ok = fetch(&format!("file://{}", inside.display()), "v", scratch.path(), &s)
            .await
            .unwrap();
        assert_eq!(ok.path, std::fs::canonicalize(&inside).unwrap());
        let e = fetch(&format!("file://{}", outside.display()), "v", scratch.path(), &s)
            .await
            .unwrap_err();
        assert!(!e.retryable && e.message.contains("outside the roots"), "{e}");
        // A link out of the root does not get out.
        let link = allowed.path().join("link.mp4");
        std::os::unix::fs::symlink(&outside, &link).unwrap();
        assert!(
            fetch(&format!("file://{}", link.display()), "v", scratch.path(), &s)
                .await
                .is_err()
        );
    }

    /// Answers every request on a fresh port with `status`, from a thread.
    fn answer_with(status: &'static str) -> u16 {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        std::thread::spawn(move || {
            use std::io::{Read, Write};
            for mut stream in listener.incoming().flatten() {
                let _ = stream.read(&mut [0u8; 2048]);
                let _ = write!(stream, "HTTP/1.0 {status}\r\nContent-Length: 0\r\n\r\n");
            }
        });
        port
    }

    #[tokio::test]
    async fn a_failed_download_names_the_url_without_its_signature() {
        let scratch = tempfile::tempdir().unwrap();
        let s = settings(vec![]);
        let signed = |port: u16| format!("http://127.0.0.1:{port}/v/clip.mp4?X-Amz-Signature=s3cr3t");
        let port = answer_with("403 Forbidden");
        let e = fetch(&signed(port), "v", scratch.path(), &s).await.unwrap_err();
        assert!(!e.retryable, "{e}");
        assert_eq!(
            e.message,
            format!("http://127.0.0.1:{port}/v/clip.mp4?…: HTTP 403 Forbidden")
        );
        // A connection refused: reqwest's own message names the URL too, unless told not to.
        let closed = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let e = fetch(&signed(closed), "v", scratch.path(), &s).await.unwrap_err();
        assert!(e.retryable, "{e}");
        assert!(
            e.message
                .starts_with(&format!("http://127.0.0.1:{closed}/v/clip.mp4?…: ")),
            "{e}"
        );
        assert!(!e.message.contains("s3cr3t"), "{e}");
        let e = fetch("s3://bucket/v.mp4?X-Amz-Signature=s3cr3t", "v", scratch.path(), &s)
            .await
            .unwrap_err();
        assert!(
            !e.message.contains("s3cr3t") && e.message.contains("s3://bucket/v.mp4?…"),
            "{e}"
        );
    }

    #[tokio::test]
    async fn youtube_without_yt_dlp_fails_for_good_with_what_to_do() {
        let scratch = tempfile::tempdir().unwrap();
        let e = fetch("youtube:dQw4w9WgXcQ", "v", scratch.path(), &settings(vec![]))
            .await
            .unwrap_err();
        assert!(!e.retryable && e.message.contains("yt-dlp is not installed"), "{e}");
        let e = fetch("gopher://x", "v", scratch.path(), &settings(vec![]))
            .await
            .unwrap_err();
        assert!(!e.retryable);
    }
}

//! What `huginn submit` reads: video files, URLs, YouTube ids, and manifests (CSV, JSONL or
//! Parquet with the 360-1M metadata columns), turned into the videos of a job. Manifest rows
//! that are not equirectangular 360° video are dropped, and counted by reason.

use anyhow::{Context, bail};
use huginn_proto::v1::VideoSpec;
use huginn_store::same_source;
use std::collections::BTreeMap;
use std::path::Path;

/// The videos to submit and what was left out.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Gathered {
    pub videos: Vec<VideoSpec>,
    /// Reason → how many rows it dropped.
    pub dropped: BTreeMap<String, usize>,
}

impl Gathered {
    pub fn dropped_total(&self) -> usize {
        self.dropped.values().sum()
    }

    fn drop_row(&mut self, reason: impl Into<String>) {
        *self.dropped.entry(reason.into()).or_default() += 1;
    }
}

/// Reads every source given on the command line, in order.
pub fn gather(sources: &[String]) -> anyhow::Result<Gathered> {
    let mut out = Gathered::default();
    for s in sources {
        let path = Path::new(s);
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        if path.is_file() && matches!(ext.as_str(), "csv" | "jsonl" | "ndjson" | "parquet") {
            let rows = match ext.as_str() {
                "csv" => read_csv(path),
                "parquet" => read_parquet(path),
                _ => read_jsonl(path),
            }
            .with_context(|| format!("manifest {}", path.display()))?;
            for (line, row) in rows.into_iter().enumerate() {
                match from_row(row) {
                    Ok(video) => out.videos.push(video),
                    // The row's columns are said: a manifest with other column names (or a
                    // CSV file read with the wrong header) is told apart from one empty cell.
                    Err(Refused::NoId { columns }) => bail!(
                        "manifest {}: row {} has no id (its columns: {}); every row needs an id, \
                         with source_uri or url where it is not a YouTube id",
                        path.display(),
                        line + 1,
                        if columns.is_empty() {
                            "none".to_owned()
                        } else {
                            columns.join(", ")
                        }
                    ),
                    Err(Refused::Dropped(reason)) => out.drop_row(reason),
                }
            }
        } else {
            out.videos.push(single(s)?);
        }
    }
    one_video_per_id(&mut out)?;
    Ok(out)
}

/// A video's id is its identity in the store: two sources under one id would be mined as one
/// video, so they are refused here, before anything is sent (a file's id is its name, so
/// `a/video.mp4` and `b/video.mp4` collide). The same source listed again (a path and its
/// `file://` URL, a signed URL with a fresh signature: [`same_source`]) is one video, sent
/// once, and the repeat is counted as dropped.
fn one_video_per_id(gathered: &mut Gathered) -> anyhow::Result<()> {
    let mut first: BTreeMap<String, String> = BTreeMap::new();
    let mut repeats = 0;
    let videos = std::mem::take(&mut gathered.videos);
    for v in videos {
        match first.get(&v.id) {
            Some(source) if !same_source(source, &v.source_uri) => bail!(
                "{source} and {} would both be submitted as video {:?} (a file's or URL's id is its name): \
                 rename one, or list them in a manifest with distinct ids; nothing was submitted",
                v.source_uri,
                v.id
            ),
            Some(_) => repeats += 1,
            None => {
                first.insert(v.id.clone(), v.source_uri.clone());
                gathered.videos.push(v);
            }
        }
    }
    for _ in 0..repeats {
        gathered.drop_row("listed again (the same video as an earlier source)");
    }
    Ok(())
}

/// One video named on the command line.
fn single(s: &str) -> anyhow::Result<VideoSpec> {
    let spec = |id: String, source_uri: String| VideoSpec {
        id,
        source_uri,
        metadata_json: "{}".into(),
        ..Default::default()
    };
    if let Some(id) = s.strip_prefix("youtube:") {
        return Ok(spec(id.into(), s.into()));
    }
    if s.starts_with("http://") || s.starts_with("https://") || s.starts_with("file://") {
        let name = s
            .split(['?', '#'])
            .next()
            .unwrap_or(s)
            .trim_end_matches('/')
            .rsplit('/')
            .next()
            .unwrap_or(s);
        if name.is_empty() {
            bail!("{s}: the URL names no file to use as the video's id");
        }
        return Ok(spec(name.into(), s.into()));
    }
    let path = Path::new(s);
    if path.is_file() {
        // Workers on other machines must see the same path: it is sent absolute.
        return Ok(spec(crate::mine::video_id(path), crate::mine::file_source_uri(path)?));
    }
    if is_youtube_id(s) {
        return Ok(spec(s.into(), format!("youtube:{s}")));
    }
    bail!("{s}: not a file, a URL (http://, https://, file://) or a YouTube id (11 characters, or youtube:ID)")
}

/// YouTube's video ids: 11 characters of [A-Za-z0-9_-].
pub fn is_youtube_id(s: &str) -> bool {
    s.len() == 11 && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// Why a manifest row gives no video.
enum Refused {
    /// The whole manifest is refused: a row must say which video it is.
    NoId { columns: Vec<String> },
    /// The row is counted as dropped, for this reason, and the rest go on.
    Dropped(String),
}
use Refused::Dropped;

/// The 360-1M metadata columns a video keeps as its own fields; the rest go to metadata.
fn from_row(mut row: serde_json::Map<String, serde_json::Value>) -> Result<VideoSpec, Refused> {
    use serde_json::Value;
    let text = |v: &Value| match v {
        Value::String(s) if !s.is_empty() => Some(s.clone()),
        Value::Number(n) => Some(n.to_string()),
        _ => None,
    };
    let number = |v: Option<&Value>| match v {
        Some(Value::Number(n)) => n.as_f64(),
        Some(Value::String(s)) => s.trim().parse::<f64>().ok(),
        _ => None,
    };
    let Some(id) = row.get("id").and_then(text) else {
        return Err(Refused::NoId {
            columns: row.keys().cloned().collect(),
        });
    };
    let width = number(row.get("width")).filter(|w| *w > 0.0);
    let height = number(row.get("height")).filter(|h| *h > 0.0);
    let aspect = number(row.get("aspect_ratio"))
        .filter(|a| *a > 0.0)
        .or_else(|| Some(width? / height?));
    // Equirectangular panoramas are 2:1; 360-1M's other formats are stereo (1:1 top-bottom,
    // 4:1 side by side) and cube maps (3:2), which Huginn does not cut views from.
    if let Some(a) = aspect
        && (a - 2.0).abs() > 0.02
    {
        let kind = match a {
            a if (a - 1.0).abs() < 0.02 => " (top-bottom stereo or square)",
            a if (a - 1.5).abs() < 0.02 => " (cube map)",
            a if (a - 4.0).abs() < 0.05 => " (side-by-side stereo)",
            a if a < 1.9 => " (a flat video)",
            _ => "",
        };
        return Err(Dropped(format!("aspect ratio {a:.2} is not 2:1 equirectangular{kind}")));
    }
    if matches!(row.get("is_live"), Some(Value::Bool(true))) {
        return Err(Dropped("a live stream".into()));
    }
    let source_uri = ["source_uri", "url", "webpage_url"]
        .iter()
        .find_map(|k| row.get(*k).and_then(text))
        .unwrap_or_else(|| format!("youtube:{id}"));
    let category = match row.get("categories").or_else(|| row.get("category")) {
        Some(Value::Array(a)) => a.iter().find_map(text),
        Some(v) => text(v).map(|s| {
            // CSV exports write lists as "['Travel & Events']".
            s.trim_matches(|c| c == '[' || c == ']' || c == '\'' || c == '"')
                .split("', '")
                .next()
                .unwrap_or_default()
                .to_owned()
        }),
        None => None,
    }
    .filter(|c| !c.is_empty());
    let spec = VideoSpec {
        title: row.get("title").and_then(text),
        duration_s: number(row.get("duration")).or_else(|| number(row.get("duration_s"))),
        category,
        width: width.map(|w| w as i32),
        height: height.map(|h| h as i32),
        fps: number(row.get("fps")).filter(|f| *f > 0.0),
        projection: aspect.map(|_| "equirectangular".into()),
        source_uri,
        id,
        metadata_json: String::new(),
    };
    for k in [
        "id",
        "title",
        "duration",
        "duration_s",
        "width",
        "height",
        "fps",
        "source_uri",
        "url",
    ] {
        row.remove(k);
    }
    Ok(VideoSpec {
        metadata_json: Value::Object(row).to_string(),
        ..spec
    })
}

fn read_csv(path: &Path) -> anyhow::Result<Vec<serde_json::Map<String, serde_json::Value>>> {
    let mut reader = csv::Reader::from_path(path)?;
    let headers = reader.headers()?.clone();
    let mut rows = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let record = record.with_context(|| format!("row {}", i + 1))?;
        let mut row = serde_json::Map::new();
        for (h, v) in headers.iter().zip(record.iter()) {
            if v.is_empty() {
                continue;
            }
            // Numbers and booleans as such, so the metadata keeps their types.
            let value = match v {
                "True" | "true" => serde_json::Value::Bool(true),
                "False" | "false" => serde_json::Value::Bool(false),
                _ if h == "id" => serde_json::Value::String(v.into()),
                _ => match (v.parse::<i64>(), v.parse::<f64>()) {
                    (Ok(i), _) => serde_json::Value::from(i),
                    (_, Ok(f)) if f.is_finite() => serde_json::Value::from(f),
                    _ => serde_json::Value::String(v.into()),
                },
            };
            row.insert(h.to_owned(), value);
        }
        rows.push(row);
    }
    Ok(rows)
}

fn read_jsonl(path: &Path) -> anyhow::Result<Vec<serde_json::Map<String, serde_json::Value>>> {
    let text = std::fs::read_to_string(path)?;
    // A byte-order mark, as some Windows tools write at the start of UTF-8 text, is not part of
    // the first row (the csv crate drops one itself).
    text.strip_prefix('\u{feff}')
        .unwrap_or(&text)
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| match serde_json::from_str(line) {
            Ok(serde_json::Value::Object(m)) => Ok(m),
            Ok(_) => bail!("line {} is not a JSON object", i + 1),
            Err(e) => bail!("line {} is not JSON: {e}", i + 1),
        })
        .collect()
}

fn read_parquet(path: &Path) -> anyhow::Result<Vec<serde_json::Map<String, serde_json::Value>>> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let reader = SerializedFileReader::new(std::fs::File::open(path)?)?;
    let mut rows = Vec::new();
    for row in reader.get_row_iter(None)? {
        match row?.to_json_value() {
            serde_json::Value::Object(m) => rows.push(m),
            other => bail!("a row is not a record: {other}"),
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn row(v: serde_json::Value) -> serde_json::Map<String, serde_json::Value> {
        v.as_object().unwrap().clone()
    }

    #[test]
    fn only_equirectangular_rows_are_kept_and_the_rest_counted_by_reason() {
        let kept = from_row(row(json!({
            "id": "abcdefghijk", "title": "Lisbon walk", "duration": 612.5, "categories": ["Travel & Events"],
            "width": 3840, "height": 1920, "fps": 30, "aspect_ratio": 2.0, "view_count": 1234
        })))
        .ok()
        .unwrap();
        assert_eq!(kept.source_uri, "youtube:abcdefghijk");
        assert_eq!(kept.category.as_deref(), Some("Travel & Events"));
        assert_eq!(
            (kept.width, kept.height, kept.duration_s),
            (Some(3840), Some(1920), Some(612.5))
        );
        let metadata: serde_json::Value = serde_json::from_str(&kept.metadata_json).unwrap();
        assert_eq!(metadata["view_count"], 1234);
        let Err(Dropped(reason)) = from_row(row(json!({"id": "x", "width": 3840, "height": 3840}))) else {
            panic!()
        };
        assert!(reason.contains("1.00") && reason.contains("stereo"), "{reason}");
        let Err(Dropped(reason)) = from_row(row(json!({"id": "x", "aspect_ratio": 1.78}))) else {
            panic!()
        };
        assert!(reason.contains("flat"), "{reason}");
        // No size at all: kept, the worker checks the projection when it decodes.
        assert!(from_row(row(json!({"id": "y"}))).is_ok());
    }

    #[test]
    fn a_row_without_an_id_refuses_the_manifest_and_says_its_columns() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("videos.csv");
        std::fs::write(&csv, "video_id,width,height\nabcdefghijk,3840,1920\n").unwrap();
        let said = gather(&[csv.display().to_string()]).err().unwrap().to_string();
        assert!(said.contains("videos.csv: row 1 has no id (its columns: "), "{said}");
        assert!(
            ["video_id", "width", "height"].iter().all(|c| said.contains(c)),
            "{said}"
        );
    }

    #[test]
    fn manifests_saved_by_windows_tools_read_as_any_other() {
        // A UTF-8 byte-order mark and CRLF line ends, as Excel and PowerShell write them.
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("videos.csv");
        std::fs::write(&csv, "\u{feff}id,width,height\r\nabcdefghijk,3840,1920\r\n").unwrap();
        let jsonl = dir.path().join("videos.jsonl");
        std::fs::write(
            &jsonl,
            "\u{feff}{\"id\": \"bcdefghijkl\", \"width\": 3840, \"height\": 1920}\r\n\r\n",
        )
        .unwrap();
        let read = gather(&[csv.display().to_string(), jsonl.display().to_string()]).unwrap();
        let ids: Vec<_> = read.videos.iter().map(|v| v.source_uri.as_str()).collect();
        assert_eq!(ids, ["youtube:abcdefghijk", "youtube:bcdefghijkl"]);
        assert_eq!(read.videos[0].width, Some(3840));
    }

    #[test]
    fn command_line_sources_become_videos() {
        assert_eq!(single("youtube:abc").unwrap().source_uri, "youtube:abc");
        assert_eq!(single("dQw4w9WgXcQ").unwrap().source_uri, "youtube:dQw4w9WgXcQ");
        let url = single("https://example.org/v/clip.mp4?sig=1").unwrap();
        assert_eq!(
            (url.id.as_str(), url.source_uri.as_str()),
            ("clip.mp4", "https://example.org/v/clip.mp4?sig=1")
        );
        let e = single("no-such-video-here").unwrap_err().to_string();
        assert!(e.contains("no-such-video-here") && e.contains("YouTube id"), "{e}");
    }

    #[test]
    fn an_id_naming_two_sources_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        for sub in ["a", "b"] {
            std::fs::create_dir(dir.path().join(sub)).unwrap();
            std::fs::write(dir.path().join(sub).join("video.mp4"), b"").unwrap();
        }
        let path = |sub: &str| dir.path().join(sub).join("video.mp4").display().to_string();
        let e = gather(&[path("a"), path("b")]).unwrap_err().to_string();
        assert!(
            e.contains("a/video.mp4") && e.contains("b/video.mp4") && e.contains("\"video.mp4\""),
            "{e}"
        );
        // The same source twice (a path and its file:// URL, a signed URL signed again) is
        // one video, sent once: the coordinator refuses an id twice in one call.
        let url = format!("file://{}", std::fs::canonicalize(path("a")).unwrap().display());
        let once = gather(&[path("a"), url]).unwrap();
        assert_eq!((once.videos.len(), once.dropped_total()), (1, 1));
        let signed = |sig: &str| format!("https://bucket.example/clip.mp4?X-Signature={sig}");
        assert_eq!(gather(&[signed("1"), signed("2")]).unwrap().videos.len(), 1);
        let e = gather(&["https://a.example/clip.mp4".into(), "https://b.example/clip.mp4".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.example") && e.contains("b.example"), "{e}");
    }
}

//! Checks of what clients send, with errors that say which field is wrong and how
//! (answered as INVALID_ARGUMENT).

use huginn_core::lease::{MAX_PRIORITY, MIN_PRIORITY};
use huginn_proto::v1 as pb;
use huginn_store::NewVideo;
use std::collections::HashSet;

/// Most videos in one Submit or AppendVideos (larger manifests are sent in parts).
pub const MAX_VIDEOS_PER_CALL: usize = 100_000;

/// The source schemes a worker can fetch.
pub const SOURCE_SCHEMES: [&str; 4] = ["file://", "http://", "https://", "youtube:"];

pub fn idempotency_key(key: &str) -> Result<Option<&str>, String> {
    if key.is_empty() {
        return Ok(None);
    }
    if key.len() > 200 {
        return Err(format!("idempotency_key is {} bytes long; the limit is 200", key.len()));
    }
    Ok(Some(key))
}

pub fn priority(p: i32) -> Result<i32, String> {
    if !(MIN_PRIORITY..=MAX_PRIORITY).contains(&p) {
        return Err(format!("priority {p} is outside {MIN_PRIORITY}..={MAX_PRIORITY}"));
    }
    Ok(p)
}

/// The job's parameters: a JSON object (empty text means the workers' defaults, `{}`).
pub fn parameters(text: &str) -> Result<serde_json::Value, String> {
    if text.trim().is_empty() {
        return Ok(serde_json::json!({}));
    }
    match serde_json::from_str::<serde_json::Value>(text) {
        Ok(v @ serde_json::Value::Object(_)) => Ok(v),
        Ok(_) => Err("parameters_json must be a JSON object".into()),
        Err(e) => Err(format!("parameters_json is not JSON: {e}")),
    }
}

pub fn worker_id(w: &str) -> Result<&str, String> {
    if w.is_empty() || w.len() > 200 {
        return Err(format!("worker_id must be 1 to 200 bytes (got {})", w.len()));
    }
    Ok(w)
}

pub fn videos(videos: &[pb::VideoSpec]) -> Result<Vec<NewVideo>, String> {
    if videos.is_empty() {
        return Err("videos is empty: a job needs at least one video".into());
    }
    if videos.len() > MAX_VIDEOS_PER_CALL {
        return Err(format!(
            "{} videos in one call; the limit is {MAX_VIDEOS_PER_CALL} (send the rest with AppendVideos)",
            videos.len()
        ));
    }
    let mut seen = HashSet::with_capacity(videos.len());
    videos
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let at = |problem: String| format!("videos[{i}] (id {:?}): {problem}", v.id);
            if v.id.is_empty() || v.id.len() > 512 {
                return Err(at(format!("id must be 1 to 512 bytes (got {})", v.id.len())));
            }
            if v.id.chars().any(char::is_control) {
                return Err(at("id contains control characters".into()));
            }
            if !seen.insert(v.id.as_str()) {
                return Err(at("the id appears twice in this call".into()));
            }
            // Shown without a signed URL's query: errors reach the coordinator's log.
            let shown = || {
                huginn_store::redacted_source(&v.source_uri)
                    .chars()
                    .take(200)
                    .collect::<String>()
            };
            if !SOURCE_SCHEMES.iter().any(|s| v.source_uri.starts_with(s)) {
                return Err(at(format!(
                    "source_uri {:?} must start with one of {}",
                    shown(),
                    SOURCE_SCHEMES.join(", ")
                )));
            }
            if v.source_uri.len() > 4096 {
                return Err(at(format!(
                    "source_uri {:?} is {} bytes, over the 4096 a source may have",
                    shown(),
                    v.source_uri.len()
                )));
            }
            let finite_positive = |name: &str, x: Option<f64>| match x {
                Some(x) if !x.is_finite() || x < 0.0 => Err(at(format!("{name} {x} must be finite and not negative"))),
                _ => Ok(()),
            };
            finite_positive("duration_s", v.duration_s)?;
            finite_positive("fps", v.fps)?;
            for (name, side) in [("width", v.width), ("height", v.height)] {
                if let Some(s) = side
                    && s <= 0
                {
                    return Err(at(format!("{name} {s} must be positive")));
                }
            }
            let metadata = if v.metadata_json.trim().is_empty() {
                serde_json::json!({})
            } else {
                match serde_json::from_str::<serde_json::Value>(&v.metadata_json) {
                    Ok(m @ serde_json::Value::Object(_)) => m,
                    _ => return Err(at("metadata_json must be a JSON object".into())),
                }
            };
            Ok(NewVideo {
                id: v.id.clone(),
                source_uri: v.source_uri.clone(),
                title: v.title.clone(),
                duration_s: v.duration_s,
                category: v.category.clone(),
                width: v.width,
                height: v.height,
                // The store requires fps > 0; 0 from a manifest means unknown.
                fps: v.fps.filter(|f| *f > 0.0),
                metadata,
                projection: v.projection.clone(),
            })
        })
        .collect()
}

/// The wire form of a stored video (what a worker's assignment carries).
pub fn spec_of(v: &NewVideo) -> pb::VideoSpec {
    pb::VideoSpec {
        id: v.id.clone(),
        source_uri: v.source_uri.clone(),
        title: v.title.clone(),
        duration_s: v.duration_s,
        category: v.category.clone(),
        width: v.width,
        height: v.height,
        fps: v.fps,
        projection: v.projection.clone(),
        metadata_json: v.metadata.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(id: &str, uri: &str) -> pb::VideoSpec {
        pb::VideoSpec {
            id: id.into(),
            source_uri: uri.into(),
            ..Default::default()
        }
    }

    #[test]
    fn errors_name_the_video_and_the_problem() {
        let e = videos(&[spec("a", "file:///a.mp4"), spec("b", "ftp://x")]).unwrap_err();
        assert!(
            e.contains("videos[1]") && e.contains("\"b\"") && e.contains("ftp://x"),
            "{e}"
        );
        // A signed URL is named without its signature; one too long, by its length.
        let e = videos(&[spec("s", "ftp://x/s.mp4?sig=s3cr3t")]).unwrap_err();
        assert!(e.contains("ftp://x/s.mp4?…") && !e.contains("s3cr3t"), "{e}");
        let long = format!("https://x/{}.mp4", "a".repeat(5000));
        let e = videos(&[spec("l", &long)]).unwrap_err();
        assert!(e.contains("5014 bytes, over the 4096") && e.len() < 400, "{e}");
        let e = videos(&[spec("a", "file:///a.mp4"), spec("a", "file:///b.mp4")]).unwrap_err();
        assert!(e.contains("twice"), "{e}");
        assert!(videos(&[]).unwrap_err().contains("empty"));
        let mut bad = spec("c", "youtube:abc");
        bad.metadata_json = "[1]".into();
        assert!(videos(&[bad]).unwrap_err().contains("metadata_json"));
        assert!(priority(101).is_err() && priority(-100).is_ok());
        assert!(parameters("[]").is_err() && parameters("").unwrap() == serde_json::json!({}));
        assert!(idempotency_key(&"k".repeat(201)).is_err());
    }

    #[test]
    fn a_valid_video_keeps_its_metadata() {
        let mut s = spec("v", "https://example.org/v.mp4");
        s.width = Some(3840);
        s.metadata_json = r#"{"view_count": 12}"#.into();
        let v = &videos(&[s]).unwrap()[0];
        assert_eq!(v.width, Some(3840));
        assert_eq!(v.metadata["view_count"], 12);
    }
}

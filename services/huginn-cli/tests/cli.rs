//! The `huginn` command line as a user runs it.

use std::process::{Command, Output};

fn huginn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_huginn"))
        .args(args)
        .output()
        .expect("run huginn")
}

fn media(name: &str) -> String {
    huginn_tests::shared_media(name).display().to_string()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn views_from_a_panorama_image_and_from_a_video_frame() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("view.png");
    let out = huginn(&[
        "views",
        &media("street_pano_a.jpg"),
        "--yaw",
        "-45",
        "--pitch",
        "10",
        "--fov",
        "90",
        "--size",
        "320",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(image::open(&png).unwrap().to_rgb8().dimensions(), (320, 320));

    let jpg = dir.path().join("tunnel.jpg");
    let out = huginn(&[
        "views",
        &media("lhc_tunnel_pano.webm"),
        "--at",
        "4.2",
        "--yaw",
        "180",
        "--size",
        "256",
        "--out",
        jpg.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(image::open(&jpg).unwrap().to_rgb8().dimensions(), (256, 256));
}

#[test]
fn views_refuses_bad_requests_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("x.png");
    let png = png.to_str().unwrap();
    let gif = dir.path().join("x.gif");
    let gif = gif.to_str().unwrap();
    let unwritable = dir.path().join("no-such-folder").join("x.png");
    let unwritable = unwritable.to_str().unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["views", "/nonexistent/pano.mp4", "--out", png], "no such file"),
        (
            &["views", &media("street_pano_a.jpg"), "--out", gif],
            "x.gif: the name must end in .png or .jpg",
        ),
        (
            &["views", &media("street_pano_a.jpg"), "--out", unwritable],
            "x.png: cannot write image: No such file or directory",
        ),
        (
            &["views", &media("street_pano_a.jpg"), "--fov", "200", "--out", png],
            "field of view",
        ),
        (
            &["views", &media("street_pano_a.jpg"), "--at", "3", "--out", png],
            "--at applies to videos",
        ),
        (
            &["views", &media("lhc_tunnel_pano.webm"), "--at", "99", "--out", png],
            "outside the video",
        ),
    ];
    for (args, expected) in cases {
        let out = huginn(args);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(text(&out).contains(expected), "{args:?}: {}", text(&out));
    }
}

#[test]
fn probe_reports_the_tunnel_video_as_stretched_equirect() {
    let out = huginn(&["probe", "--json", &media("lhc_tunnel_pano.webm")]);
    assert!(out.status.success(), "{}", text(&out));
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["codec"], "vp8");
    assert_eq!(info["panorama"]["two_to_one"], false);
    let out = huginn(&["probe", &media("lhc_tunnel_pano.webm")]);
    assert!(text(&out).contains("NOT 2:1"), "{}", text(&out));
}

#[test]
fn demo_and_synth_refuse_a_bad_rate_or_out_before_rendering_anything() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let out = huginn(&["demo", "--rate", "0", "--out", out_dir.to_str().unwrap()]);
    assert!(!out.status.success(), "{}", text(&out));
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("--rate 0: rate_fps 0 must be"), "{said}");
    assert!(!out_dir.exists(), "the scene was rendered first");
    // An --out that is a file is named as one.
    std::fs::write(&out_dir, "").unwrap();
    let out = huginn(&["synth", "--out", out_dir.to_str().unwrap(), "--seconds", "1"]);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && said.contains("is a file, not a folder"),
        "{said}"
    );
}

#[test]
fn probe_of_a_file_that_is_not_what_its_name_says_prints_one_line() {
    // FFmpeg's MJPEG decoder logs this at its fatal level; only Huginn's own line may show.
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("photo.jpg");
    std::fs::write(&fake, "not a picture\n").unwrap();
    let out = huginn(&["probe", fake.to_str().unwrap()]);
    assert!(!out.status.success(), "{}", text(&out));
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(said.lines().count(), 1, "{said}");
    assert!(said.starts_with("huginn: ") && said.contains("photo.jpg"), "{said}");
}

#[test]
fn synth_writes_a_video_and_its_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("scene");
    let out = huginn(&[
        "synth",
        "--out",
        out_dir.to_str().unwrap(),
        "--seconds",
        "1",
        "--fps",
        "4",
        "--width",
        "256",
        "--scene",
        "loop",
        "--seed",
        "9",
        "--moving-object",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth["format"], "huginn-synth/1");
    assert_eq!(truth["frames"].as_array().unwrap().len(), 4);
    assert_eq!(truth["config"]["kind"], "loop");
    assert_eq!(truth["scene"]["moving"].as_array().unwrap().len(), 1);
    assert!(out_dir.join("video.mp4").exists());
    let bad = huginn(&["synth", "--out", out_dir.to_str().unwrap(), "--width", "250"]);
    assert!(
        !bad.status.success() && text(&bad).contains("multiple of 4"),
        "{}",
        text(&bad)
    );
    let bad = huginn(&["synth", "--out", out_dir.to_str().unwrap(), "--scene", "forest"]);
    assert!(
        !bad.status.success() && text(&bad).contains("room, street or loop"),
        "{}",
        text(&bad)
    );
    // Run again into the same folder, it writes over its own scene.
    let half_second_into = |folder: &std::path::Path| {
        huginn(&[
            "synth",
            "--out",
            folder.to_str().unwrap(),
            "--seconds",
            "0.5",
            "--width",
            "256",
        ])
    };
    let again = half_second_into(&out_dir);
    assert!(again.status.success(), "{}", text(&again));
    // But not over a video.mp4 or truth.json it did not write.
    let own = dir.path().join("own");
    std::fs::create_dir(&own).unwrap();
    for (name, other) in [("video.mp4", "truth.json"), ("truth.json", "video.mp4")] {
        std::fs::write(own.join(name), "someone's own file").unwrap();
        let refused = half_second_into(&own);
        assert!(
            !refused.status.success()
                && text(&refused).contains(&format!("holds a {name} that no earlier huginn synth wrote")),
            "{}",
            text(&refused)
        );
        assert_eq!(std::fs::read_to_string(own.join(name)).unwrap(), "someone's own file");
        assert!(!own.join(other).exists());
        std::fs::remove_file(own.join(name)).unwrap();
    }
}

#[test]
fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let out = huginn(&[
        "demo",
        "--out",
        out_dir.to_str().unwrap(),
        "--seconds",
        "2",
        "--scene",
        "street",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("2 frames, 8 views"), "{stdout}");
    assert_eq!(std::fs::read_dir(out_dir.join("views")).unwrap().count(), 8);
    // The results are in the SQLite store, and a second run replaces them (no duplicates).
    // It mined the video and evaluated the stored pairs against the truth.
    assert!(
        stdout.contains("video.mp4: 2 frames") && stdout.contains("pairs kept"),
        "{stdout}"
    );
    assert!(
        stdout.contains("precision") && stdout.contains("model calls per kept pair"),
        "{stdout}"
    );
    let first: Vec<&str> = stdout
        .lines()
        .filter(|l| l.contains("pairs kept") || l.contains("pairs stored"))
        .collect();
    let again = huginn(&[
        "demo",
        "--out",
        out_dir.to_str().unwrap(),
        "--seconds",
        "2",
        "--scene",
        "street",
    ]);
    let again_out = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success(), "{}", text(&again));
    assert!(
        again_out.contains("(replacing the results stored before)"),
        "{again_out}"
    );
    let second: Vec<&str> = again_out
        .lines()
        .filter(|l| l.contains("pairs kept") || l.contains("pairs stored"))
        .map(|l| l.trim_end_matches(" (replacing the results stored before)"))
        .collect();
    assert_eq!(first, second);
    assert!(out_dir.join("huginn.db").exists());
}

#[test]
fn migrate_creates_the_sqlite_schema_and_is_idempotent() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite:{}", dir.path().join("mine.db").display());
    for _ in 0..2 {
        let out = huginn(&["migrate", "--db", &url]);
        assert!(out.status.success(), "{}", text(&out));
        assert!(text(&out).contains("schema is up to date (sqlite)"), "{}", text(&out));
    }
    let out = huginn(&["migrate", "--db", "mysql://nope"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("\"mysql://nope\" is not supported"),
        "{}",
        text(&out)
    );
}

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "huginn failed: {}", text(out));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("not JSON ({e}): {}", text(out)))
}

#[test]
fn pair_estimates_the_street_panoramas_and_a_video_pair() {
    let (a, b) = (media("street_pano_a.jpg"), media("street_pano_b.jpg"));
    let estimate = json(&huginn(&["pair", &a, &b, "--yaw", "0,0"]));
    assert_eq!(estimate["overlapping"], true, "{estimate}");
    assert_eq!(estimate["motion"], "translation");
    let t: Vec<f64> = serde_json::from_value(estimate["translation_direction"].clone()).unwrap();
    assert!(t[2].abs() > 0.9, "translation along the road (the view's z): {t:?}");
    assert!(estimate["rotation"]["angle_deg"].as_f64().unwrap() < 3.0);
    let q = &estimate["rotation"]["quaternion"];
    assert!(q["w"].as_f64().unwrap() > 0.99, "{q}");
    assert!(estimate["threshold"].as_f64().unwrap() > 0.0);
    assert!(estimate["scale"]["source"].is_string());

    // Opposite headings of the two panoramas share nothing.
    let apart = json(&huginn(&["pair", &a, &b, "--yaw", "0,180"]));
    assert_eq!(apart["overlapping"], false, "{apart}");

    // Two frames of the tunnel video, looking down the tunnel.
    let video = json(&huginn(&[
        "pair",
        &media("lhc_tunnel_pano.webm"),
        "--at",
        "1,2",
        "--yaw",
        "0,0",
    ]));
    assert_eq!(video["overlapping"], true, "{video}");
    assert_eq!(video["a"]["time_s"], 1.0);
}

#[test]
fn pair_refuses_bad_requests_with_the_reason() {
    let (a, b) = (media("street_pano_a.jpg"), media("street_pano_b.jpg"));
    let video = media("lhc_tunnel_pano.webm");
    for (args, says) in [
        (vec!["pair", &a, &b], "--fov"),
        (vec!["pair", &a, &b, "--yaw", "0,0,90"], "--yaw takes two values"),
        (vec!["pair", &a, &b, "--yaw", "0,0", "--model", "orb"], "\"orb\""),
        (
            vec!["pair", &a, &b, "--yaw", "0,0", "--model", "dust3r:/missing.onnx"],
            "/missing.onnx",
        ),
        (vec!["pair", &a, &b, "--yaw", "0,0", "--device", "tpu"], "\"tpu\""),
        (vec!["pair", &video, "--yaw", "0,0"], "--at"),
        (vec!["pair", &video, "--at", "1,2"], "--yaw"),
        (vec!["pair", &a, "--at", "1,2", "--yaw", "0,0"], "needs a video"),
        (vec!["pair", "/missing.png", &b, "--fov", "90"], "/missing.png"),
    ] {
        let out = huginn(&args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let message = String::from_utf8_lossy(&out.stderr);
        assert!(message.contains(says), "{args:?}: {message}");
    }
    // A file that is no image is named once, with what is wrong with it.
    let out = huginn(&["pair", &video, &b, "--fov", "90"]);
    assert!(!out.status.success());
    let message = String::from_utf8_lossy(&out.stderr);
    assert!(message.contains("cannot decode image"), "{message}");
    assert_eq!(message.matches("lhc_tunnel_pano.webm").count(), 1, "{message}");
}

#[test]
fn mine_then_eval_a_synthetic_video() {
    let dir = tempfile::tempdir().unwrap();
    let video = synth_scene(
        dir.path(),
        "scene",
        &[
            "--scene",
            "street",
            "--seconds",
            "5",
            "--fps",
            "2",
            "--width",
            "1024",
            "--seed",
            "2",
        ],
    );
    let config = dir.path().join("mine.toml");
    // Views and a window of its own, so that an eval that did not read them would count the
    // truth over other views and frame pairs than those mined.
    std::fs::write(
        &config,
        "size_px = 320\nwindow = 6\nyaws_deg = [45.0, 135.0, 225.0, 315.0]\n[refine]\nmax_calls = 1\n",
    )
    .unwrap();
    let db = format!("sqlite:{}", dir.path().join("m.db").display());
    let mine_as_configured = || mine_with(&video, &db, &config, &[]);
    let mine = mine_as_configured();
    assert!(mine.status.success(), "{}", text(&mine));
    let summary = String::from_utf8_lossy(&mine.stdout);
    assert!(
        summary.contains("video.mp4: 5 frames") && summary.contains("pairs kept"),
        "{summary}"
    );
    let truth = video.with_file_name("truth.json");
    // Eval reads the views and window from the parameter set the video was mined with.
    let eval_with = |extra: &[&str]| {
        let mut args = vec!["eval", "--truth", truth.to_str().unwrap(), "--db", &db, "--json"];
        args.extend(extra);
        huginn(&args)
    };
    let evaluate = || json(&eval_with(&[]));
    let eval = evaluate();
    assert!(eval["stored_pairs"].as_u64().unwrap() > 5, "{eval}");
    assert!(eval["precision"].as_f64().unwrap() >= 0.9, "{eval}");
    // 25 of 27 at the views mined; counted at the default views, 27 of 35 (0.77).
    assert!(eval["recall"].as_f64().unwrap() >= 0.85, "{eval}");
    // Every one of the 10 frame pairs holds a true pair, and one of them was stored.
    let count = |field: &str| eval[field].as_u64().unwrap();
    assert!(
        count("true_frame_pairs") >= 3 && count("true_frame_pairs") <= count("true_pairs"),
        "{eval}"
    );
    assert!(count("true_frame_pairs_found") <= count("true_frame_pairs"), "{eval}");
    assert!(eval["frame_pair_recall"].as_f64().unwrap() >= 0.9, "{eval}");
    assert!(eval["model_calls_per_kept_pair"].as_f64().unwrap() >= 1.0);
    // The frame pairs' panorama poses, measured beside the view pairs'.
    let frame_poses = &eval["frame_poses"];
    assert!(frame_poses["frame_pairs"].as_u64().unwrap() >= 3, "{eval}");
    assert!(
        frame_poses["median_rotation_error_deg"].as_f64().unwrap() <= 1.0,
        "{eval}"
    );
    assert!(
        frame_poses["median_direction_error_deg"].as_f64().unwrap() <= 5.0,
        "{eval}"
    );
    // The truth of another video by the same file name is refused, not read as this one's:
    // one shorter (and smaller), and one of the same size but a second longer.
    let other_truth = |name: &str, seconds: &str, width: &str| {
        let other = synth_scene(
            dir.path(),
            name,
            &["--seconds", seconds, "--fps", "2", "--width", width],
        );
        let folder = other.parent().unwrap();
        let refused = huginn(&[
            "eval",
            "--truth",
            folder.join("truth.json").to_str().unwrap(),
            "--db",
            &db,
        ]);
        assert!(!refused.status.success(), "{}", text(&refused));
        String::from_utf8_lossy(&refused.stderr).into_owned()
    };
    let err = other_truth("small", "2", "256");
    assert!(
        err.contains("describes a 256×128 video of 4 frames at 2 fps (2.00 s)")
            && err.contains("video.mp4 lasts 5.00 s: the truth is another video's"),
        "{err}"
    );
    let err = other_truth("longer", "6", "1024");
    assert!(
        err.contains("describes a 1024×512 video of 12 frames at 2 fps (6.00 s)")
            && err.contains("video.mp4 lasts 5.00 s: the truth is another video's"),
        "{err}"
    );
    // A --config that agrees changes nothing; one that does not is refused, naming how.
    assert_eq!(json(&eval_with(&["--config", config.to_str().unwrap()])), eval);
    let other = dir.path().join("other.toml");
    std::fs::write(&other, "window = 5\n").unwrap();
    let refused = eval_with(&["--config", other.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr).into_owned();
    assert!(
        !refused.status.success() && err.contains("window 6 when mined, 5 there") && err.contains("size_px 320"),
        "{err}"
    );

    // The effective config prints as TOML; bad input is refused with the reason.
    let print_config = |config: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["mine", video.to_str().unwrap(), "--config", config.to_str().unwrap()];
        args.extend(extra);
        args.push("--print-config");
        huginn(&args)
    };
    let printed = print_config(&config, &["--window", "5"]);
    assert!(printed.stderr.is_empty(), "{}", text(&printed));
    let printed = String::from_utf8_lossy(&printed.stdout);
    assert!(
        printed.contains("window = 5") && printed.contains("size_px = 320"),
        "{printed}"
    );
    // Valid settings that work against each other are warned of, not refused.
    let turned = dir.path().join("turned.toml");
    std::fs::write(&turned, "[refine]\nfirst_turn = \"shared_content\"\n").unwrap();
    let warned = print_config(&turned, &[]);
    let said = String::from_utf8_lossy(&warned.stderr);
    assert!(
        warned.status.success() && said.contains("warning:") && said.contains("without a depth model"),
        "{}",
        text(&warned)
    );
    // A reader never creates a database: a mistyped path is named, and no file is left. Nor
    // does `mine` where it has nothing to store.
    let absent = dir.path().join("absent.db");
    let absent_db = format!("sqlite:{}", absent.display());
    let empty = dir.path().join("empty.db");
    std::fs::write(&empty, b"").unwrap();
    let empty_db = format!("sqlite:{}", empty.display());
    // Where no Postgres listens, the cause at once (not 30 s later, "pool timed out").
    let closed = huginn_tests::ClosedPort::reserve();
    let port = closed.port;
    let nowhere = format!("postgres://postgres@127.0.0.1:{port}/postgres");
    // A password in the URL is not repeated in the message.
    let with_password = format!("postgres://postgres:s3cr3t@127.0.0.1:{port}/postgres");
    let shown = format!("postgres://postgres:…@127.0.0.1:{port}/postgres");
    for (args, named) in [
        (
            vec!["eval", "--truth", truth.to_str().unwrap(), "--db", nowhere.as_str()],
            &nowhere,
        ),
        (
            vec!["mine", video.to_str().unwrap(), "--db", nowhere.as_str()],
            &nowhere,
        ),
        (
            vec![
                "eval",
                "--truth",
                truth.to_str().unwrap(),
                "--db",
                with_password.as_str(),
            ],
            &shown,
        ),
        (
            vec!["mine", video.to_str().unwrap(), "--db", with_password.as_str()],
            &shown,
        ),
        (vec!["migrate", "--db", with_password.as_str()], &shown),
    ] {
        let started = std::time::Instant::now();
        let out = huginn(&args);
        let said = text(&out);
        assert!(!out.status.success(), "{args:?}");
        assert!(
            said.contains(named.as_str()) && said.contains("refused"),
            "{args:?}: {said}"
        );
        assert!(!said.contains("s3cr3t"), "{args:?}: {said}");
        assert!(
            started.elapsed() < std::time::Duration::from_secs(10),
            "{args:?}: {:?}",
            started.elapsed()
        );
    }
    for (args, says) in [
        (
            vec!["eval", "--truth", truth.to_str().unwrap(), "--db", absent_db.as_str()],
            "absent.db: no such database",
        ),
        (
            vec!["eval", "--truth", truth.to_str().unwrap(), "--db", empty_db.as_str()],
            "empty.db: not a Huginn database",
        ),
        (
            vec!["mine", "/missing.mp4", "--db", db.as_str()],
            "/missing.mp4: no such video file",
        ),
        (
            vec!["mine", video.to_str().unwrap(), "--db", "mysql://u:s3cr3t@h/db"],
            "opening mysql://u:…@h/db: database URL \"mysql://u:…@h/db\" is not supported",
        ),
        (
            vec!["mine", dir.path().to_str().unwrap(), "--db", db.as_str()],
            "is a directory, not a video file",
        ),
        // A flag's bad value is named by the flag, and a file's by the file (the config test).
        (
            vec!["mine", video.to_str().unwrap(), "--window", "1"],
            "--window 1: window 1 must be at least 2",
        ),
        (
            vec!["mine", video.to_str().unwrap(), "--size", "1"],
            "--size 1: views: ",
        ),
        (
            vec!["eval", "--truth", "/missing.json", "--db", db.as_str()],
            "/missing.json",
        ),
        // The video given for its truth, and the truth for a video.
        (
            vec!["eval", "--truth", video.to_str().unwrap(), "--db", db.as_str()],
            "video.mp4: not a valid truth file: expected value at line 1 column 1",
        ),
        (
            vec!["mine", truth.to_str().unwrap(), "--db", db.as_str()],
            "truth.json: not a recognised video container",
        ),
        // Nor does a run none of whose videos can be read (checked below).
        (
            vec!["mine", truth.to_str().unwrap(), "--db", absent_db.as_str()],
            "truth.json: not a recognised video container",
        ),
        // An id the database does not hold: it says which it does.
        (
            vec![
                "eval",
                "--truth",
                truth.to_str().unwrap(),
                "--db",
                db.as_str(),
                "--video",
                "nope",
            ],
            "holds no video \"nope\" (mined videos video.mp4); --video ID names the one to evaluate",
        ),
    ] {
        let out = huginn(&args);
        assert!(!out.status.success(), "{args:?}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(says),
            "{args:?}: {}",
            text(&out)
        );
        // Nothing was stored, and nothing says it was.
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("stored in"),
            "{args:?}: {}",
            text(&out)
        );
    }

    assert!(!absent.exists(), "eval or mine created {}", absent.display());
    // An I/O error is told once, not again as its own cause.
    for args in [
        vec!["mine", video.to_str().unwrap(), "--config", "/missing.toml"],
        vec!["eval", "--truth", "/missing.json", "--db", db.as_str()],
    ] {
        let said = String::from_utf8_lossy(&huginn(&args).stderr).into_owned();
        assert_eq!(said.matches("No such file or directory").count(), 1, "{args:?}: {said}");
    }

    // Nothing stored is lost to a second run. The id is the file name: another file of the
    // same name is refused, alone or beside the first, and the first's pairs stay.
    let stored = eval["stored_pairs"].as_u64().unwrap();
    let pairs_now = || evaluate()["stored_pairs"].as_u64().unwrap();
    let other_dir = dir.path().join("other");
    std::fs::create_dir(&other_dir).unwrap();
    let namesake = other_dir.join("video.mp4");
    std::fs::copy(&video, &namesake).unwrap();
    for args in [
        vec!["mine", namesake.to_str().unwrap(), "--db", db.as_str()],
        vec![
            "mine",
            video.to_str().unwrap(),
            namesake.to_str().unwrap(),
            "--db",
            db.as_str(),
        ],
    ] {
        let out = huginn(&args);
        let said = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: {}", text(&out));
        assert!(
            said.contains("other/video.mp4") && said.contains("\"video.mp4\"") && said.contains("nothing was mined"),
            "{args:?}: {said}"
        );
    }
    assert_eq!(pairs_now(), stored);
    // Mining the same video again skips it (a batch run again resumes), unless --replace,
    // and says which settings would have changed.
    let again = mine_as_configured();
    assert!(again.status.success(), "{}", text(&again));
    let said = String::from_utf8_lossy(&again.stdout).into_owned();
    assert!(
        said.contains("already mined into this database") && !said.contains("other settings"),
        "{said}"
    );
    let again = huginn(&["mine", video.to_str().unwrap(), "--db", &db]);
    assert!(again.status.success(), "{}", text(&again));
    let said = String::from_utf8_lossy(&again.stdout).into_owned();
    assert!(
        said.contains("already mined into this database")
            && said.contains("with other settings (")
            && said.contains("window 6 when mined, 20 now")
            && said.contains("refine.max_calls 1 when mined, 4 now"),
        "{said}"
    );
    // --replace-changed skips a video stored with the run's own settings and mines again one
    // stored with others; run again, it skips that one too (so a stopped run of it resumes).
    let replace_changed = |config: &std::path::Path| {
        let out = mine_with(&video, &db, config, &["--replace-changed"]);
        assert!(out.status.success(), "{}", text(&out));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let same = "already mined into this database with these settings";
    let said = replace_changed(&config);
    assert!(said.contains(same), "{said}");
    assert_eq!(pairs_now(), stored);
    let narrower = dir.path().join("narrower.toml");
    std::fs::write(
        &narrower,
        "size_px = 320\nwindow = 3\nyaws_deg = [45.0, 135.0, 225.0, 315.0]\n[refine]\nmax_calls = 1\n",
    )
    .unwrap();
    let said = replace_changed(&narrower);
    assert!(said.contains("replacing the results stored before"), "{said}");
    assert_ne!(pairs_now(), stored, "a window of 3 keeps fewer pairs than one of 6");
    let said = replace_changed(&narrower);
    assert!(said.contains(same), "{said}");
    // A video that cannot be mined is named and the run goes on with the rest; the exit
    // status says that one failed.
    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"not a video").unwrap();
    let out = huginn(&[
        "mine",
        junk.to_str().unwrap(),
        video.to_str().unwrap(),
        "--db",
        &db,
        "--config",
        config.to_str().unwrap(),
        "--replace",
    ]);
    assert!(!out.status.success(), "{}", text(&out));
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("1 of 2 videos failed") && said.contains("junk.mp4: not a recognised video"),
        "{said}"
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("replacing the results stored before"),
        "{}",
        text(&out)
    );
    assert_eq!(pairs_now(), stored, "mining is deterministic");
}

/// Runs a store query from a plain test.
fn block_on<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(f)
}

/// The state and lease epoch of a video in a database, once it holds one.
fn leased_epoch(db: &str, video: &str) -> Option<(String, i64)> {
    block_on(async {
        let store = huginn_store::Store::open_existing(db).await.ok()?;
        let record = store.video(video).await.ok()?;
        Some((record.state, record.current_epoch))
    })
}

/// Sends `signal` ("-INT", "-TERM") to a running huginn.
fn send(signal: &str, run: &std::process::Child) {
    let sent = Command::new("kill")
        .args([signal, &run.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
}

/// Waits until video.mp4 is leased at `epoch` in `db`: a run has started mining it.
fn wait_for_lease(db: &str, epoch: i64) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while leased_epoch(db, "video.mp4") != Some(("leased".to_owned(), epoch)) {
        assert!(
            std::time::Instant::now() < deadline,
            "no lease {epoch} of video.mp4 in {db}"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// A synthetic scene rendered by `huginn synth ARGS` into `dir/name`: its video.mp4 (its
/// truth.json beside it).
fn synth_scene(dir: &std::path::Path, name: &str, args: &[&str]) -> std::path::PathBuf {
    let scene = dir.join(name);
    let mut all = vec!["synth", "--out", scene.to_str().unwrap()];
    all.extend(args);
    let out = huginn(&all);
    assert!(out.status.success(), "{}", text(&out));
    scene.join("video.mp4")
}

/// `huginn mine VIDEO --db DB --config CONFIG FLAGS…`, run to its end.
fn mine_with(video: &std::path::Path, db: &str, config: &std::path::Path, flags: &[&str]) -> Output {
    let mut args = vec![
        "mine",
        video.to_str().unwrap(),
        "--db",
        db,
        "--config",
        config.to_str().unwrap(),
    ];
    args.extend(flags);
    huginn(&args)
}

/// A synthetic street of `seconds` at 4 fps in `dir/name/video.mp4`.
fn street(dir: &std::path::Path, name: &str, seconds: &str) -> std::path::PathBuf {
    synth_scene(
        dir,
        name,
        &[
            "--scene",
            "street",
            "--seconds",
            seconds,
            "--fps",
            "4",
            "--width",
            "1024",
        ],
    )
}

/// `huginn mine` started in the background with small views and one refinement call a pair.
fn spawn_mine(dir: &std::path::Path, db: &str, videos: &[&std::path::Path], flags: &[&str]) -> std::process::Child {
    let config = dir.join("small.toml");
    std::fs::write(&config, "size_px = 256\n[refine]\nmax_calls = 1\n").unwrap();
    let mut args = vec!["mine", "--db", db, "--config", config.to_str().unwrap()];
    args.extend(flags);
    args.extend(videos.iter().map(|v| v.to_str().unwrap()));
    Command::new(env!("CARGO_BIN_EXE_huginn"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run huginn")
}

/// A batch of two streets, video.mp4 of `seconds` and other.mp4 of 2 s, and the SQLite
/// database to mine them into.
fn a_batch_of_two(dir: &std::path::Path, seconds: &str) -> (std::path::PathBuf, std::path::PathBuf, String) {
    let video = street(dir, "scene", seconds);
    let other = dir.join("other.mp4");
    std::fs::copy(street(dir, "other", "2"), &other).unwrap();
    (video, other, format!("sqlite:{}", dir.join("h.db").display()))
}

/// Two runs of one batch at once on one database (a researcher who started it twice): the
/// second takes the video over, the first's commit is fenced out and named as such, and the
/// first run goes on with its other videos rather than stopping.
#[test]
fn a_video_another_run_took_over_is_named_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let (contested, other, db) = a_batch_of_two(dir.path(), "6");
    // The first run samples 12 frames of the contested video, the second 6, so the second
    // leases it long before the first can commit.
    let first = spawn_mine(dir.path(), &db, &[&contested, &other], &["--rate", "2"]);
    wait_for_lease(&db, 1);
    let second = spawn_mine(dir.path(), &db, &[&contested], &["--rate", "1"]);
    wait_for_lease(&db, 2);
    let first = first.wait_with_output().unwrap();
    let second = second.wait_with_output().unwrap();
    assert!(second.status.success(), "{}", text(&second));
    assert!(
        String::from_utf8_lossy(&second.stderr).contains("warning: video.mp4: ")
            && String::from_utf8_lossy(&second.stderr).contains("mining it here takes it over"),
        "{}",
        text(&second)
    );
    assert!(!first.status.success(), "{}", text(&first));
    let said = String::from_utf8_lossy(&first.stderr);
    assert!(
        said.contains("1 of 2 videos failed")
            && said.contains("scene/video.mp4: another huginn mine took this video over in sqlite:")
            && said.contains("this run's results were not written"),
        "{said}"
    );
    assert!(
        String::from_utf8_lossy(&first.stdout).contains("other.mp4: "),
        "{}",
        text(&first)
    );
    // The second run's results are the contested video's, and the first run's other video
    // is stored beside them.
    assert_eq!(leased_epoch(&db, "video.mp4"), Some(("done".to_owned(), 2)));
    assert_eq!(
        leased_epoch(&db, "other.mp4").map(|(state, _)| state),
        Some("done".to_owned())
    );
}

/// A run killed part-way leaves its video leased with nothing stored: eval says the mining
/// did not finish (not "run huginn mine first"), and the next run takes it over and finishes.
#[test]
fn a_run_stopped_part_way_is_told_apart_and_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let video = street(dir.path(), "scene", "4");
    let truth = video.with_file_name("truth.json");
    let db = format!("sqlite:{}", dir.path().join("h.db").display());
    let mut stopped = spawn_mine(dir.path(), &db, &[&video], &["--rate", "1"]);
    wait_for_lease(&db, 1);
    stopped.kill().unwrap();
    stopped.wait().unwrap();
    let eval = || huginn(&["eval", "--truth", truth.to_str().unwrap(), "--db", &db]);
    let out = eval();
    assert!(!out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("video video.mp4 has no results yet: its mining did not finish"),
        "{}",
        text(&out)
    );
    let resumed = spawn_mine(dir.path(), &db, &[&video], &["--rate", "1"])
        .wait_with_output()
        .unwrap();
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert!(
        String::from_utf8_lossy(&resumed.stderr).contains("leased by a run that has not ended"),
        "{}",
        text(&resumed)
    );
    assert_eq!(leased_epoch(&db, "video.mp4"), Some(("done".to_owned(), 2)));
    let out = eval();
    assert!(out.status.success(), "{}", text(&out));
}

/// Ctrl-C or SIGTERM stops a run within one batch of model calls: the video being mined is
/// handed back (queued, its attempt released, nothing stored), the run says what it left
/// undone, and the same command run again resumes it.
#[test]
fn ctrl_c_or_sigterm_hands_the_video_back_and_the_same_command_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (video, other, db) = a_batch_of_two(dir.path(), "4");
    // SIGTERM, as a batch scheduler sends at a job's time limit, stops it the same way.
    for (round, (signal, name)) in [("-INT", "Ctrl-C"), ("-TERM", "SIGTERM")].into_iter().enumerate() {
        let run = spawn_mine(dir.path(), &db, &[&video, &other], &["--rate", "2"]);
        let epoch = round as i64 + 1;
        wait_for_lease(&db, epoch);
        send(signal, &run);
        let out = run.wait_with_output().unwrap();
        assert!(!out.status.success(), "{}", text(&out));
        let said = String::from_utf8_lossy(&out.stderr);
        assert!(
            said.contains(&format!(
                "huginn: stopped ({name}): video.mp4 was being mined and is not stored, 1 more not started"
            )) && said.contains("the same command again resumes"),
            "{said}"
        );
        // The notice the signal printed at once, with the bars out of its way.
        assert!(
            said.contains(&format!(
                "huginn: {name}: stopping after the current batch of model calls"
            )),
            "{said}"
        );
        assert_eq!(leased_epoch(&db, "video.mp4"), Some(("queued".to_owned(), epoch)));
        assert_eq!(leased_epoch(&db, "other.mp4"), None);
    }
    let resumed = spawn_mine(dir.path(), &db, &[&video, &other], &["--rate", "2"])
        .wait_with_output()
        .unwrap();
    assert!(resumed.status.success(), "{}", text(&resumed));
    // Handed back, not left leased: nothing to take over.
    assert!(
        !String::from_utf8_lossy(&resumed.stderr).contains("has not ended"),
        "{}",
        text(&resumed)
    );
    assert_eq!(leased_epoch(&db, "video.mp4"), Some(("done".to_owned(), 3)));
    assert_eq!(leased_epoch(&db, "other.mp4"), Some(("done".to_owned(), 1)));
    // A --replace run stopped part-way: the video it was mining again keeps its earlier
    // results, and stays in the dataset's totals with them; the same command starts over.
    let replacing = spawn_mine(dir.path(), &db, &[&video, &other], &["--rate", "2", "--replace"]);
    wait_for_lease(&db, 4);
    send("-INT", &replacing);
    let out = replacing.wait_with_output().unwrap();
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(
            "huginn: stopped (Ctrl-C): video.mp4 was being mined again and keeps its earlier results, 1 more not started; \
             the same command again starts over (--replace mines every video again; \
             --replace-changed only those stored with other settings)"
        ),
        "{}",
        text(&out)
    );
    assert_eq!(leased_epoch(&db, "video.mp4"), Some(("queued".to_owned(), 4)));
    let totals = block_on(async {
        let store = huginn_store::Store::open_existing(&db).await.unwrap();
        store
            .numbers_for_tests("SELECT CAST(videos AS DOUBLE PRECISION) FROM dataset_totals WHERE is_total")
            .await
            .unwrap()
    });
    assert_eq!(totals, vec![Some(2.0)]);
}

/// The angle in degrees between two rotations given as row-major 3×3 JSON matrices.
fn angle_between(a: &serde_json::Value, b: &serde_json::Value) -> f64 {
    let m = |v: &serde_json::Value| -> Vec<Vec<f64>> { serde_json::from_value(v.clone()).unwrap() };
    let (a, b) = (m(a), m(b));
    // trace(Aᵀ·B) = Σ a_ij·b_ij
    let trace: f64 = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| a[i][j] * b[i][j])
        .sum();
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// A dataset builder mines a street and exports it: every stored pair becomes a line whose
/// two images are the views mining cut (the same pixels `huginn views` cuts at that frame and
/// those angles) and whose pose the images bear out; the export can be filtered, repeated,
/// pointed at a moved video, and never writes into a folder of someone else's files.
#[test]
fn export_writes_every_stored_pair_as_two_images_and_their_pose() {
    let dir = tempfile::tempdir().unwrap();
    let video = street(dir.path(), "scene", "3");
    let db = format!("sqlite:{}", dir.path().join("e.db").display());
    let config = dir.path().join("small.toml");
    std::fs::write(&config, "size_px = 256\n[refine]\nmax_calls = 1\n").unwrap();
    let mine = mine_with(&video, &db, &config, &[]);
    assert!(mine.status.success(), "{}", text(&mine));
    let truth = video.with_file_name("truth.json");
    let eval = json(&huginn(&[
        "eval",
        "--truth",
        truth.to_str().unwrap(),
        "--db",
        &db,
        "--json",
    ]));
    let stored = eval["stored_pairs"].as_u64().unwrap() as usize;
    assert!(stored > 5, "{eval}");

    let out = dir.path().join("dataset");
    let export = |extra: &[&str]| {
        let mut args = vec!["export", "--db", &db, "--out", out.to_str().unwrap()];
        args.extend(extra);
        huginn(&args)
    };
    let lines = || -> Vec<serde_json::Value> {
        std::fs::read_to_string(out.join("pairs.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let done = export(&["--format", "png"]);
    assert!(done.status.success(), "{}", text(&done));
    assert!(
        text(&done).contains(&format!("video.mp4: {stored} pairs")),
        "{}",
        text(&done)
    );
    let pairs = lines();
    assert_eq!(pairs.len(), stored);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("export.json")).unwrap()).unwrap();
    assert_eq!(manifest["format"], "huginn-export/1");
    assert_eq!(manifest["complete"], true);
    let frame_pairs = std::fs::read_to_string(out.join("frame_pairs.jsonl")).unwrap();
    assert!(frame_pairs.lines().count() >= 3, "{frame_pairs}");
    for p in &pairs {
        for image in ["image_a", "image_b"] {
            let path = out.join(p[image].as_str().unwrap());
            assert!(path.is_file(), "{p}");
        }
        assert_eq!(p["width"], 256);
        let fx = p["intrinsics"]["fx"].as_f64().unwrap();
        let fov = p["fov_deg"].as_f64().unwrap();
        assert!(
            (fx - 255.0 / (2.0 * (fov.to_radians() / 2.0).tan())).abs() < 1e-9,
            "{p}"
        );
    }

    // The views are mining's: `huginn views` cuts the same pixels at that frame and angles
    // (the video is narrower than mining's working width, so both cut the decoded panorama).
    let best = pairs
        .iter()
        .max_by(|x, y| x["mu"].as_f64().unwrap().total_cmp(&y["mu"].as_f64().unwrap()))
        .unwrap();
    let again = dir.path().join("again.png");
    let cut = huginn(&[
        "views",
        video.to_str().unwrap(),
        "--at",
        &best["time_b_s"].to_string(),
        "--yaw",
        &best["view_b"]["yaw_deg"].to_string(),
        "--pitch",
        &best["view_b"]["pitch_deg"].to_string(),
        "--fov",
        &best["fov_deg"].to_string(),
        "--size",
        "256",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(cut.status.success(), "{}", text(&cut));
    assert!(
        std::fs::read(&again).unwrap() == std::fs::read(out.join(best["image_b"].as_str().unwrap())).unwrap(),
        "{best}"
    );
    // And the pose is the images': estimated again from the two files, it is the stored one.
    let (a, b) = (
        out.join(best["image_a"].as_str().unwrap()),
        out.join(best["image_b"].as_str().unwrap()),
    );
    let estimate = json(&huginn(&[
        "pair",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--fov",
        &best["fov_deg"].to_string(),
    ]));
    assert_eq!(estimate["overlapping"], true, "{estimate}");
    let off = angle_between(&estimate["rotation"]["matrix"], &best["rotation_b_from_a"]);
    assert!(
        off < 1.0,
        "{off}° between the stored pose and the images' own: {best} {estimate}"
    );

    // Filtered: only the metric pairs; run again into the same folder, which it replaces.
    let metric = pairs.iter().filter(|p| !p["translation_m"].is_null()).count();
    let again = export(&["--metric-only"]);
    assert!(again.status.success(), "{}", text(&again));
    assert_eq!(lines().len(), metric);
    assert!(
        !out.join(best["image_a"].as_str().unwrap())
            .with_extension("png")
            .exists(),
        "the earlier export's PNG views are gone"
    );
    assert!(lines().iter().all(|p| p["image_a"].as_str().unwrap().ends_with(".jpg")));

    // Bad requests are named and change nothing.
    let mine_folder = dir.path().join("mine");
    std::fs::create_dir(&mine_folder).unwrap();
    std::fs::write(mine_folder.join("notes.txt"), b"mine").unwrap();
    let refused = huginn(&["export", "--db", &db, "--out", mine_folder.to_str().unwrap()]);
    assert!(!refused.status.success());
    assert!(
        text(&refused).contains("no earlier huginn export wrote"),
        "{}",
        text(&refused)
    );
    assert_eq!(std::fs::read_dir(&mine_folder).unwrap().count(), 1);
    let unknown = export(&["--video", "nosuch.mp4"]);
    assert!(!unknown.status.success());
    assert!(
        text(&unknown).contains("nosuch.mp4") && text(&unknown).contains("video.mp4"),
        "{}",
        text(&unknown)
    );

    // A video moved since it was mined is named, and found again with --media.
    let moved = dir.path().join("moved");
    std::fs::create_dir(&moved).unwrap();
    std::fs::rename(&video, moved.join("video.mp4")).unwrap();
    let lost = export(&[]);
    assert!(!lost.status.success());
    assert!(
        text(&lost).contains("video.mp4: not exported") && text(&lost).contains("--media"),
        "{}",
        text(&lost)
    );
    // A shorter video by that name is not the one mined: its frames are not at the mined times.
    let impostor = street(dir.path(), "impostor", "2");
    let wrong = export(&["--media", impostor.parent().unwrap().to_str().unwrap()]);
    assert!(!wrong.status.success());
    assert!(
        !out.join("views/video.mp4").exists(),
        "no views are left of a video not exported"
    );
    assert!(
        text(&wrong).contains("not the video that was mined"),
        "{}",
        text(&wrong)
    );
    // (A video named twice is exported once.)
    let found = export(&[
        "--media",
        moved.to_str().unwrap(),
        "--video",
        "video.mp4",
        "--video",
        "video.mp4",
    ]);
    assert!(found.status.success(), "{}", text(&found));
    assert_eq!(lines().len(), stored);
}

//! Docker and Kubernetes cannot run here, so the deployment files are checked against the
//! binaries instead: they parse, and every image, command, flag, environment variable and
//! port they name is one the binaries know.

use huginn_tests::{binary, repo_root};
use serde_yaml_ng::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Read by `huginn_service::init_tracing`, not a flag.
const PROCESS_ENV: [&str; 1] = ["HUGINN_LOG"];
const IMAGE: &str = "huginn:latest";

/// The flags and environment variables a binary's `--help` lists.
fn interface(bin: &str) -> (BTreeSet<String>, BTreeSet<String>) {
    let out = Command::new(binary(bin)).arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout).into_owned();
    let flags = help
        .split_whitespace()
        .filter(|w| w.starts_with("--"))
        .map(|w| w.trim_end_matches([',', '.']).split('=').next().unwrap().to_owned())
        .collect();
    let mut envs: BTreeSet<String> = help
        .split("[env: ")
        .skip(1)
        .map(|rest| rest.split(['=', ']']).next().unwrap().to_owned())
        .collect();
    envs.extend(PROCESS_ENV.map(String::from));
    (flags, envs)
}

fn documents(path: &str) -> Vec<Value> {
    let text = std::fs::read_to_string(repo_root().join(path)).unwrap();
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|d| serde::Deserialize::deserialize(d).unwrap_or_else(|e| panic!("{path} does not parse: {e}")))
        .collect()
}

fn str_of<'a>(v: &'a Value, path: &[&str]) -> Option<&'a str> {
    let mut v = v;
    for k in path {
        v = v.get(*k)?;
    }
    v.as_str()
}

fn port_of(addr: &str) -> u16 {
    addr.rsplit(':').next().unwrap().parse().unwrap()
}

/// Checks one container (Kubernetes) or service (compose): its image, its command, its
/// flags and its environment. Returns its environment as given.
fn check_container(what: &str, image: &str, command: &[String], env: &BTreeMap<String, String>) -> String {
    assert_eq!(image, IMAGE, "{what}: image");
    let bin = command.first().unwrap_or_else(|| panic!("{what}: no command"));
    assert!(
        bin == "huginn-coordinator" || bin == "huginn-worker",
        "{what}: unknown command {bin}"
    );
    let (flags, envs) = interface(bin);
    for arg in command.iter().skip(1).filter(|a| a.starts_with("--")) {
        assert!(flags.contains(arg.as_str()), "{what}: {bin} has no flag {arg}");
    }
    for name in env.keys() {
        assert!(envs.contains(name), "{what}: {bin} reads no {name} (it reads {envs:?})");
    }
    bin.clone()
}

fn env_list(container: &Value) -> BTreeMap<String, String> {
    container
        .get("env")
        .and_then(Value::as_sequence)
        .into_iter()
        .flatten()
        .map(|e| {
            let name = str_of(e, &["name"]).unwrap().to_owned();
            let value = str_of(e, &["value"]).unwrap_or_default().to_owned();
            (name, value)
        })
        .collect()
}

#[test]
fn kubernetes_manifests_agree_with_the_binaries() {
    let dir = "deploy/kubernetes";
    let kustomization = &documents(&format!("{dir}/kustomization.yaml"))[0];
    let mut all = Vec::new();
    for resource in kustomization["resources"].as_sequence().unwrap() {
        all.extend(documents(&format!("{dir}/{}", resource.as_str().unwrap())));
    }
    all.extend(documents(&format!("{dir}/secret.example.yaml")));
    let by_kind = |kind: &str| -> Vec<&Value> { all.iter().filter(|d| str_of(d, &["kind"]) == Some(kind)).collect() };

    // Keys shared through the ConfigMap and the Secret must each be read by some binary.
    let (_, coordinator_env) = interface("huginn-coordinator");
    let (_, worker_env) = interface("huginn-worker");
    let mut shared_keys = Vec::new();
    for doc in by_kind("ConfigMap").into_iter().chain(by_kind("Secret")) {
        let data = doc
            .get("data")
            .or_else(|| doc.get("stringData"))
            .unwrap()
            .as_mapping()
            .unwrap();
        for key in data.keys() {
            let key = key.as_str().unwrap().to_owned();
            assert!(
                coordinator_env.contains(&key) || worker_env.contains(&key),
                "{key} is read by neither binary"
            );
            shared_keys.push(key);
        }
    }
    assert!(
        shared_keys.iter().any(|k| k == "HUGINN_WORKER_TOKEN")
            && shared_keys.iter().any(|k| k == "HUGINN_DATABASE_URL")
    );

    let mut deployments = BTreeMap::new();
    for d in by_kind("Deployment") {
        let name = str_of(d, &["metadata", "name"]).unwrap().to_owned();
        let spec = &d["spec"]["template"]["spec"];
        let c = &spec["containers"][0];
        let mut command: Vec<String> = c["command"]
            .as_sequence()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().into())
            .collect();
        if let Some(args) = c.get("args").and_then(Value::as_sequence) {
            command.extend(args.iter().map(|v| v.as_str().unwrap().to_owned()));
        }
        let env = env_list(c);
        let bin = check_container(&name, str_of(c, &["image"]).unwrap(), &command, &env);
        let ports: BTreeMap<String, u16> = c["ports"]
            .as_sequence()
            .unwrap()
            .iter()
            .map(|p| {
                (
                    str_of(p, &["name"]).unwrap().to_owned(),
                    p["containerPort"].as_u64().unwrap() as u16,
                )
            })
            .collect();
        // Each port the container declares is one its binary listens on.
        let listens = |var: &str| env.get(var).map(|a| port_of(a));
        if bin == "huginn-coordinator" {
            assert_eq!(
                listens("HUGINN_LISTEN"),
                ports.get("grpc").copied(),
                "{name}: gRPC port"
            );
            assert!(
                !env["HUGINN_LISTEN"].starts_with("127."),
                "{name} must listen beyond loopback"
            );
        } else {
            assert_eq!(
                listens("HUGINN_HEALTH_LISTEN"),
                ports.get("health").copied(),
                "{name}: health port"
            );
            let grace = spec["terminationGracePeriodSeconds"].as_u64().unwrap() as f64;
            let drain: f64 = env["HUGINN_DRAIN_SECONDS"].parse().unwrap();
            assert!(
                grace > drain,
                "{name}: the grace period ({grace} s) must outlast the drain ({drain} s)"
            );
            let hook = c["lifecycle"]["preStop"]["exec"]["command"].as_sequence().unwrap();
            assert!(
                hook.iter().any(|p| p.as_str().unwrap().contains("kill -TERM 1")),
                "{name}: drain hook"
            );
        }
        assert_eq!(
            listens("HUGINN_METRICS_LISTEN"),
            ports.get("metrics").copied(),
            "{name}: metrics port"
        );
        let scraped = str_of(
            &d["spec"]["template"],
            &["metadata", "annotations", "prometheus.io/port"],
        )
        .unwrap();
        assert_eq!(
            scraped.parse::<u16>().ok(),
            ports.get("metrics").copied(),
            "{name}: scrape port"
        );
        for probe in ["readinessProbe", "livenessProbe"] {
            if let Some(port) = c.get(probe).and_then(|p| p["grpc"]["port"].as_u64()) {
                assert!(
                    ports.values().any(|p| u64::from(*p) == port),
                    "{name}: {probe} on an undeclared port"
                );
            }
        }
        deployments.insert(name, (bin, ports));
    }
    assert_eq!(deployments.len(), 2);

    // The Service reaches the coordinator's named ports, and workers reach the Service.
    let service = by_kind("Service")[0];
    let service_name = str_of(service, &["metadata", "name"]).unwrap();
    let (_, coordinator_ports) = &deployments[service_name];
    for p in service["spec"]["ports"].as_sequence().unwrap() {
        let target = str_of(p, &["targetPort"]).unwrap();
        assert_eq!(
            coordinator_ports.get(target).map(|&n| u64::from(n)),
            p["port"].as_u64(),
            "service port {target}"
        );
    }
    let config = by_kind("ConfigMap")[0];
    let coordinator_url = str_of(config, &["data", "HUGINN_COORDINATOR"]).unwrap();
    assert_eq!(
        coordinator_url,
        format!("http://{service_name}:{}", coordinator_ports["grpc"])
    );

    // KEDA scales the worker Deployment on a metric the coordinator exports.
    let scaled = by_kind("ScaledObject")[0];
    let target = str_of(scaled, &["spec", "scaleTargetRef", "name"]).unwrap();
    assert_eq!(deployments[target].0, "huginn-worker");
    let query = str_of(&scaled["spec"]["triggers"][0], &["metadata", "query"]).unwrap();
    let exported = std::fs::read_to_string(repo_root().join("services/huginn-coordinator/src/service.rs")).unwrap();
    for metric in query
        .split(|c: char| !(c.is_alphanumeric() || c == '_'))
        .filter(|w| w.starts_with("huginn_"))
    {
        assert!(
            exported.contains(&format!("\"{metric}\"")),
            "KEDA queries {metric}, which the coordinator does not export"
        );
    }
}

#[test]
fn docker_compose_agrees_with_the_binaries_and_the_dockerfile() {
    let compose = &documents("docker-compose.yml")[0];
    let services = compose["services"].as_mapping().unwrap();
    for name in ["coordinator", "worker"] {
        let s = &services[name];
        let command: Vec<String> = s["command"]
            .as_sequence()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().into())
            .collect();
        let env: BTreeMap<String, String> = s["environment"]
            .as_mapping()
            .unwrap()
            .iter()
            .map(|(k, v)| {
                (
                    k.as_str().unwrap().to_owned(),
                    v.as_str().map(String::from).unwrap_or_default(),
                )
            })
            .collect();
        check_container(name, str_of(s, &["image"]).unwrap(), &command, &env);
        if name == "worker" {
            let coordinator = &env["HUGINN_COORDINATOR"];
            let listen = str_of(&services["coordinator"], &["environment", "HUGINN_LISTEN"]).unwrap();
            assert_eq!(coordinator, &format!("http://coordinator:{}", port_of(listen)));
            let grace: f64 = str_of(s, &["stop_grace_period"])
                .unwrap()
                .trim_end_matches('s')
                .parse()
                .unwrap();
            assert!(grace > env["HUGINN_DRAIN_SECONDS"].parse::<f64>().unwrap());
        }
    }
    // The healthcheck uses a flag the worker has.
    let check: Vec<String> = services["coordinator"]["healthcheck"]["test"]
        .as_sequence()
        .unwrap()
        .iter()
        .skip(1)
        .map(|v| v.as_str().unwrap().into())
        .collect();
    check_container("coordinator healthcheck", IMAGE, &check, &BTreeMap::new());
    // The image holds every binary the files start.
    let dockerfile = std::fs::read_to_string(repo_root().join("deploy/Dockerfile")).unwrap();
    for bin in ["huginn", "huginn-coordinator", "huginn-worker"] {
        assert!(
            dockerfile.contains(&format!("target/release/{bin} "))
                || dockerfile.contains(&format!("target/release/{bin}\n")),
            "{bin} missing from the image"
        );
    }
    assert!(str_of(&services["coordinator"], &["build", "dockerfile"]) == Some("deploy/Dockerfile"));
}

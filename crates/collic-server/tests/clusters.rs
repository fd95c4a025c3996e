//! Cluster runs and fleet export over HTTP: synthetic populations with known
//! reaction types are imported with `POST /parameter-sets` into the real
//! server (test-double runner, temporary SQLite file), clustered with
//! `POST /clusters` and exported with `GET /clusters/export`.

mod support;

use std::net::SocketAddr;

use collic_cluster::adjusted_rand_index;
use collic_server::ServerConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use support::http::{req, Response};
use support::schema::{check_response, openapi_doc};
use support::serve::{self, Running};

/// A server on a fresh SQLite file (fields drop in order: the server stops
/// before its folder goes).
struct TestServer {
    addr: SocketAddr,
    _server: Running,
    _dir: tempfile::TempDir,
}

fn start(configure: impl FnOnce(&mut ServerConfig)) -> TestServer {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut config = ServerConfig::with_db(dir.path().join("collic.db"));
    config.bind = "127.0.0.1:0".parse().expect("addr");
    configure(&mut config);
    let server = serve::spawn(config);
    TestServer {
        addr: server.addr,
        _server: server,
        _dir: dir,
    }
}

/// The test double's PD bounds: k_p [0, 2], k_d [0, 0.5], tau [0.01, 0.3].
const BOUNDS: [(&str, f64, f64); 3] = [("k_p", 0.0, 2.0), ("k_d", 0.0, 0.5), ("tau", 0.01, 0.3)];

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Three PD reaction types (stiff-slow, soft-fast, damped), `sizes` subjects
/// each, Gaussian spread; returns (subject, type, parameters) rows.
fn three_types(seed: u64, sizes: [usize; 3]) -> Vec<(String, usize, Value)> {
    let centres = [[0.45, 0.05, 0.10], [1.40, 0.10, 0.16], [0.80, 0.35, 0.05]];
    let stds = [
        [0.06, 0.012, 0.008],
        [0.08, 0.015, 0.010],
        [0.07, 0.02, 0.007],
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::new();
    for (g, size) in sizes.iter().enumerate() {
        for i in 0..*size {
            let mut p = serde_json::Map::new();
            for (j, (name, lo, hi)) in BOUNDS.iter().enumerate() {
                let v = (centres[g][j] + stds[g][j] * gauss(&mut rng)).clamp(*lo, *hi);
                p.insert(name.to_string(), json!(v));
            }
            rows.push((format!("type{g}-s{i:02}"), g, Value::Object(p)));
        }
    }
    rows
}

fn import(addr: SocketAddr, rows: &[(String, usize, Value)]) {
    for (subject, g, params) in rows {
        let r = req("POST", "/parameter-sets")
            .json(&json!({
                "subject": subject,
                "controller": "pd",
                "parameters": params,
                "cost": 0.01 * (*g as f64 + 1.0),
                "model_id": "test-model",
                "model_version": "1",
                "provenance": {"source": "synthetic population", "tag": format!("type{g}")},
            }))
            .send(addr);
        assert_eq!(r.status, 201, "{}", r.text());
    }
}

fn post_cluster(addr: SocketAddr, body: &Value) -> Response {
    req("POST", "/clusters").json(body).send(addr)
}

/// Subject -> cluster of a ClusterRun's result.
fn by_subject(run: &Value) -> Vec<(String, usize)> {
    let mut v: Vec<(String, usize)> = run["result"]["points"]
        .as_array()
        .expect("points")
        .iter()
        .map(|p| {
            (
                p["subject_id"].as_str().expect("subject").to_string(),
                p["cluster"].as_u64().expect("cluster") as usize,
            )
        })
        .collect();
    v.sort();
    v
}

fn ari_vs_types(run: &Value) -> f64 {
    let pairs = by_subject(run);
    let truth: Vec<usize> = pairs
        .iter()
        .map(|(s, _)| s[4..5].parse().expect("type digit"))
        .collect();
    let found: Vec<usize> = pairs.iter().map(|(_, c)| *c).collect();
    adjusted_rand_index(&truth, &found)
}

fn assert_problem(r: &Response, status: u16, field: &str) {
    assert_eq!(r.status, status, "{}", r.text());
    assert_eq!(
        r.header("content-type"),
        Some("application/problem+json"),
        "{}",
        r.text()
    );
    let body = r.json();
    let fields: Vec<&str> = body["errors"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|e| e["field"].as_str())
        .collect();
    assert!(fields.contains(&field), "want field {field}: {body}");
}

#[test]
fn three_reaction_types_are_recovered_and_exported() {
    let doc = openapi_doc();
    let server = start(|_| {});
    let rows = three_types(2026, [25, 40, 55]);
    import(server.addr, &rows);

    // k = auto (default settings), stored and served.
    let r = post_cluster(server.addr, &json!({"controller": "pd"}));
    assert_eq!(r.status, 201, "{}", r.text());
    check_response(&doc, "/clusters", "post", &r);
    let run = r.json();
    let id = run["id"].as_str().expect("id").to_string();
    assert_eq!(
        r.header("location"),
        Some(format!("/clusters/{id}").as_str())
    );
    let result = &run["result"];
    assert_eq!(result["schema"], "collic-clusters/1");
    assert_eq!(result["n_sets"], 120);
    assert_eq!(result["k"], 3, "k scores: {}", result["k_scores"]);
    assert_eq!(result["model_id"], "test-model");
    let ari = ari_vs_types(&run);
    println!(
        "k-means, bounds: k = {}, ARI = {ari:.4}, silhouette = {}",
        result["k"], result["silhouette"]
    );
    assert!(ari >= 0.9, "ARI {ari}");
    let sizes: Vec<u64> = result["clusters"]
        .as_array()
        .expect("clusters")
        .iter()
        .map(|c| c["size"].as_u64().expect("size"))
        .collect();
    assert_eq!(sizes, vec![55, 40, 25]);
    assert_eq!(
        run["config"]["input_sets"].as_array().map(Vec::len),
        Some(120)
    );

    // Same request again: the same result (deterministic with the seed).
    let again = post_cluster(server.addr, &json!({"controller": "pd"})).json();
    assert_eq!(again["result"], run["result"]);
    assert_ne!(again["id"], run["id"]);

    // GET by id is the stored run; the list omits points.
    let got = req("GET", &format!("/clusters/{id}")).send(server.addr);
    assert_eq!(got.status, 200);
    check_response(&doc, "/clusters/{id}", "get", &got);
    assert_eq!(got.json()["result"], run["result"]);
    let list = req("GET", "/clusters?controller=pd&limit=10").send(server.addr);
    assert_eq!(list.status, 200);
    check_response(&doc, "/clusters", "get", &list);
    let list = list.json();
    assert_eq!(list["total"], 2);
    assert!(list["items"][0]["result"].get("points").is_none());
    assert_eq!(
        req("GET", "/clusters?controller=reflex")
            .send(server.addr)
            .json()["total"],
        0
    );

    // Gaussian mixture and z-score normalisation find the same types.
    for body in [
        json!({"controller": "pd", "method": "gmm"}),
        json!({"controller": "pd", "normalise": "zscore", "seed": 9}),
    ] {
        let run = post_cluster(server.addr, &body).json();
        assert_eq!(run["result"]["k"], 3, "{body}");
        let ari = ari_vs_types(&run);
        println!("{body}: ARI = {ari:.4}");
        assert!(ari >= 0.9, "{body}: ARI {ari}");
    }

    // A filter: only two of the types (by tag is not a range; by max_cost is).
    let two = post_cluster(
        server.addr,
        &json!({"controller": "pd", "filter": {"max_cost": 0.025}}),
    );
    assert_eq!(two.status, 201, "{}", two.text());
    let two = two.json();
    assert_eq!(two["result"]["n_sets"], 65);
    assert_eq!(two["result"]["k"], 2);
    let tagged = post_cluster(
        server.addr,
        &json!({"controller": "pd", "k": 1, "filter": {"tag": "type2"}}),
    )
    .json();
    assert_eq!(tagged["result"]["n_sets"], 55);

    // Fleet export, JSON: sizes in proportion, every value inside the bounds.
    let e = req(
        "GET",
        "/clusters/export?controller=pd&k=auto&format=json&fleet_size=3000&seed=5",
    )
    .send(server.addr);
    assert_eq!(e.status, 200, "{}", e.text());
    check_response(&doc, "/clusters/export", "get", &e);
    assert_eq!(
        e.header("content-disposition"),
        Some("attachment; filename=\"fleet-pd.json\"")
    );
    let fleet = e.json();
    assert_eq!(fleet["schema"], "collic-fleet/2");
    assert_eq!(fleet["sampling"]["method"], "copula");
    assert_eq!(fleet["sampling"]["support"], "minmax");
    assert_eq!(fleet["sampling"]["seed"], 5);
    assert_eq!(fleet["provenance"]["cluster_run"]["id"], Value::Null);
    assert_eq!(
        fleet["provenance"]["cluster_run"]["config"]["input_sets"]
            .as_array()
            .map(Vec::len),
        Some(120)
    );
    assert_eq!(fleet["k"], 3);
    assert!(fleet.get("points").is_none());
    let occupants = fleet["fleet"].as_array().expect("fleet");
    assert_eq!(occupants.len(), 3000);
    let mut counts = [0usize; 3];
    for o in occupants {
        counts[o["cluster"].as_u64().expect("cluster") as usize] += 1;
        for (name, lo, hi) in BOUNDS {
            let v = o["values"][name].as_f64().expect("value");
            assert!((lo..=hi).contains(&v), "{name} = {v}");
        }
    }
    for (c, want) in [55.0, 40.0, 25.0].iter().enumerate() {
        let got = counts[c] as f64 / 3000.0;
        assert!((got - want / 120.0).abs() < 0.04, "cluster {c}: {got}");
    }
    let same = req(
        "GET",
        "/clusters/export?controller=pd&k=auto&format=json&fleet_size=3000&seed=5",
    )
    .send(server.addr);
    assert_eq!(same.body, e.body, "seeded export");

    // CSV of the stored run.
    let csv = req(
        "GET",
        &format!("/clusters/export?cluster_run={id}&format=csv&fleet_size=7&seed=2"),
    )
    .send(server.addr);
    assert_eq!(csv.status, 200, "{}", csv.text());
    check_response(&doc, "/clusters/export", "get", &csv);
    assert_eq!(csv.header("content-type"), Some("text/csv; charset=utf-8"));
    assert_eq!(
        csv.header("content-disposition"),
        Some("attachment; filename=\"fleet-pd.csv\"")
    );
    let text = csv.text();
    assert!(text.starts_with("# collic-fleet/2 "), "{text}");
    assert!(text.contains(&format!("# cluster run {id}, ")), "{text}");
    assert!(text.contains("sampling copula minmax seed 2"), "{text}");
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    assert_eq!(lines.next(), Some("occupant,cluster,k_p[1],k_d[s],tau[s]"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 7);
    assert!(rows[0].starts_with("1,"));
    assert_eq!(rows[6].split(',').count(), 5);
}

#[test]
fn reordered_import_gives_the_same_partition() {
    let rows = three_types(77, [20, 33, 60]);
    let a = start(|_| {});
    import(a.addr, &rows);
    let mut reversed = rows.clone();
    reversed.reverse();
    let b = start(|_| {});
    import(b.addr, &reversed);
    let ra = post_cluster(a.addr, &json!({"controller": "pd", "seed": 4})).json();
    let rb = post_cluster(b.addr, &json!({"controller": "pd", "seed": 4})).json();
    assert_eq!(ra["result"]["k"], 3);
    assert_eq!(rb["result"]["k"], 3);
    // Stored ids differ between the databases, the partition by subject must not.
    let (pa, pb) = (by_subject(&ra), by_subject(&rb));
    let la: Vec<usize> = pa.iter().map(|x| x.1).collect();
    let lb: Vec<usize> = pb.iter().map(|x| x.1).collect();
    assert_eq!(
        pa.iter().map(|x| &x.0).collect::<Vec<_>>(),
        pb.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    assert_eq!(adjusted_rand_index(&la, &lb), 1.0);
    assert!(ari_vs_types(&ra) >= 0.9);
}

#[test]
fn bad_cluster_requests_are_4xx_problems() {
    let server = start(|_| {});
    let addr = server.addr;
    // No parameter sets yet.
    assert_problem(
        &post_cluster(addr, &json!({"controller": "pd"})),
        422,
        "controller",
    );
    import(addr, &three_types(3, [2, 2, 2]));
    let cases = [
        (json!({"controller": "nope"}), "controller"),
        (json!({}), "controller"),
        (json!({"controller": "reflex"}), "controller"),
        (json!({"controller": "pd", "k": 7}), "k"),
        (json!({"controller": "pd", "k": 0}), "k"),
        (json!({"controller": "pd", "k": "three"}), "k"),
        (json!({"controller": "pd", "k_min": 5, "k_max": 3}), "k_max"),
        (json!({"controller": "pd", "k_min": 1}), "k_min"),
        (json!({"controller": "pd", "method": "dbscan"}), "method"),
        (
            json!({"controller": "pd", "normalise": "minmax"}),
            "normalise",
        ),
        (json!({"controller": "pd", "seed": -1}), "seed"),
        (json!({"controller": "pd", "colour": "red"}), "colour"),
        (
            json!({"controller": "pd", "filter": {"since": "yesterday"}}),
            "filter/since",
        ),
        (
            json!({"controller": "pd", "filter": {"max_cost": "low"}}),
            "filter/max_cost",
        ),
        (
            json!({"controller": "pd", "filter": {"model": "other"}}),
            "filter",
        ),
        (
            json!({"controller": "pd", "filter": {"max_cost": 0.0}}),
            "filter",
        ),
    ];
    for (body, field) in cases {
        let r = post_cluster(addr, &body);
        assert_problem(&r, 422, field);
    }
    // k auto over 2..=8 with 6 sets tries 2..=5; k = 6 (one per set) is allowed.
    assert_eq!(post_cluster(addr, &json!({"controller": "pd"})).status, 201);
    assert_eq!(
        post_cluster(addr, &json!({"controller": "pd", "k": 6})).status,
        201
    );
    let r = req("POST", "/clusters")
        .header("content-type", "application/json")
        .body(b"{not json".to_vec())
        .send(addr);
    assert_eq!(r.status, 400);
    let r = req("POST", "/clusters")
        .header("content-type", "text/plain")
        .body(b"{}".to_vec())
        .send(addr);
    assert_eq!(r.status, 415);

    for (query, field) in [
        ("controller=pd&fleet_size=0", "fleet_size"),
        ("controller=pd&fleet_size=100001", "fleet_size"),
        ("controller=pd&fleet_size=ten", "fleet_size"),
        ("controller=pd&format=xml", "format"),
        ("controller=pd&format=madymo", "format"),
        ("controller=pd&format=lsdyna&fleet_size=10001", "fleet_size"),
        ("controller=pd&format=collic&fleet_size=20000", "fleet_size"),
        ("controller=pd&sampling=joint", "sampling"),
        ("controller=pd&support=p05-p90", "support"),
        ("controller=pd&lsdyna_prefix=N", "lsdyna_prefix"),
        (
            "controller=pd&format=lsdyna&lsdyna_prefix=HEADNECK",
            "lsdyna_prefix",
        ),
        (
            "controller=pd&format=lsdyna&lsdyna_names=k_p:PROPORTIONAL",
            "lsdyna_names/k_p",
        ),
        (
            "controller=pd&format=lsdyna&lsdyna_names=k_p:K_D",
            "lsdyna_names",
        ),
        (
            "controller=pd&format=lsdyna&lsdyna_names=stim_max:S",
            "lsdyna_names/stim_max",
        ),
        (
            "controller=pd&format=lsdyna&lsdyna_names=k_p",
            "lsdyna_names",
        ),
        ("controller=pd&fleet_seed=-3", "fleet_seed"),
        ("controller=pd&k=9", "k"),
        ("controller=nope", "controller"),
        ("controller=pd&seed=x", "seed"),
        ("controller=pd&colour=red", "colour"),
        ("", "controller"),
    ] {
        let r = req("GET", &format!("/clusters/export?{query}")).send(addr);
        assert_problem(&r, 422, field);
    }
    let missing = "00000000-0000-0000-0000-000000000000";
    let r = req("GET", &format!("/clusters/export?cluster_run={missing}")).send(addr);
    assert_eq!(r.status, 404);
    assert_eq!(
        req("GET", &format!("/clusters/{missing}"))
            .send(addr)
            .status,
        404
    );
    assert_eq!(req("GET", "/clusters?limit=0").send(addr).status, 400);
    assert_eq!(req("GET", "/healthz").send(addr).status, 200);
}

#[test]
fn cluster_posts_need_the_token_when_set() {
    let server = start(|c| c.token = Some("s3cret".into()));
    let r = post_cluster(server.addr, &json!({"controller": "pd"}));
    assert_eq!(r.status, 401);
    let r = req("POST", "/clusters")
        .header("authorization", "Bearer s3cret")
        .json(&json!({"controller": "pd"}))
        .send(server.addr);
    assert_problem(&r, 422, "controller");
    assert_eq!(req("GET", "/clusters").send(server.addr).status, 200);
}

#[test]
fn occupant_model_formats_name_their_provenance_and_repeat_byte_for_byte() {
    use collic_cluster::formats::{read_occupants, unzip};
    let doc = openapi_doc();
    let server = start(|_| {});
    import(server.addr, &three_types(11, [20, 30, 40]));
    let run = post_cluster(server.addr, &json!({"controller": "pd"})).json();
    let id = run["id"].as_str().expect("id").to_string();
    let get = |query: &str| req("GET", &format!("/clusters/export?{query}")).send(server.addr);

    // LS-DYNA: a zip of includes, the same bytes for the same query.
    let q = format!("cluster_run={id}&format=lsdyna&fleet_size=50&seed=3&lsdyna_prefix=N");
    let a = get(&q);
    assert_eq!(a.status, 200, "{}", a.text());
    check_response(&doc, "/clusters/export", "get", &a);
    assert_eq!(a.header("content-type"), Some("application/zip"));
    assert_eq!(
        a.header("content-disposition"),
        Some("attachment; filename=\"fleet-pd.lsdyna.zip\"")
    );
    assert_eq!(get(&q).body, a.body, "byte-identical archive");
    let entries = unzip(&a.body).expect("zip");
    assert_eq!(entries.len(), 52);
    let fleet: Value = serde_json::from_slice(&entries[1].1).expect("fleet.json");
    assert_eq!(fleet["provenance"]["cluster_run"]["id"], json!(id));
    assert_eq!(fleet["provenance"]["cluster_run"]["config"], run["config"]);
    assert_eq!(fleet["sampling"]["seed"], 3);
    for (c, stored) in run["result"]["clusters"]
        .as_array()
        .expect("clusters")
        .iter()
        .enumerate()
    {
        assert_eq!(fleet["clusters"][c]["members"], stored["members"]);
    }
    let include = String::from_utf8(entries[2].1.clone()).expect("text");
    assert!(include.starts_with("*KEYWORD\n"), "{include}");
    assert!(include.contains(&format!("cluster run {id}")), "{include}");
    assert!(include.contains("\nRNK_P "), "{include}");

    // JSON with the same settings: the same occupants, and again the same bytes.
    let jq = format!("cluster_run={id}&format=json&fleet_size=50&seed=3");
    let j = get(&jq);
    assert_eq!(j.status, 200, "{}", j.text());
    check_response(&doc, "/clusters/export", "get", &j);
    assert_eq!(get(&jq).body, j.body);
    assert_eq!(j.json()["fleet"], fleet["fleet"]);

    // collic occupant files.
    let c = get(&format!(
        "cluster_run={id}&format=collic&fleet_size=12&seed=3"
    ));
    assert_eq!(c.status, 200, "{}", c.text());
    check_response(&doc, "/clusters/export", "get", &c);
    let occupants = read_occupants(&c.body, "fleet.zip").expect("occupants");
    assert_eq!(occupants.len(), 12);
    assert_eq!(occupants[0].controller, "pd");
    assert_eq!(
        occupants[0].provenance.cluster_run.as_deref(),
        Some(id.as_str())
    );
    assert_eq!(occupants[0].model_id, "test-model");

    // Independent sampling and robust supports are recorded.
    let r = get(&format!(
        "cluster_run={id}&fleet_size=5&sampling=independent&support=p05-p95"
    ))
    .json();
    assert_eq!(r["sampling"]["method"], "independent");
    assert_eq!(r["sampling"]["support"], "p05-p95");

    // A run of another controller, an unknown format.
    let r = get(&format!("cluster_run={id}&controller=reflex"));
    assert_problem(&r, 422, "cluster_run");
    let r = get(&format!("cluster_run={id}&format=pdf"));
    assert_problem(&r, 422, "format");

    // A fleet simulation stored next to the run (as `collic fleet simulate
    // --db` does) is served by GET /fleet-simulations.
    let db = server._dir.path().join("collic.db");
    let summary = json!({
        "schema": "collic-fleet-sim/1", "scenario": "dil-braking", "controller": "pd",
        "model_id": "test-model", "provenance": {"cluster_run": id},
        "metrics": [{"name": "peak_head_flexion", "unit": "deg", "min": 9.0, "p05": 9.5,
            "p25": 11.0, "p50": 12.0, "p75": 13.0, "p95": 14.5, "max": 15.0, "mean": 12.0}],
        "occupants": [{"occupant": 1, "cluster": 0, "status": "ok", "peaks": {"peak_head_flexion": 12.0}}],
    });
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let stored = rt.block_on(async {
        let store = collic_store::Store::open(&db).await.expect("open");
        store
            .insert_fleet_simulation(&collic_store::NewFleetSimulation {
                cluster_run_id: Some(id.clone()),
                controller: "pd".into(),
                scenario: "dil-braking".into(),
                n_occupants: 1,
                summary: summary.clone(),
            })
            .await
            .expect("insert")
    });
    let list = req("GET", &format!("/fleet-simulations?cluster_run={id}")).send(server.addr);
    assert_eq!(list.status, 200, "{}", list.text());
    check_response(&doc, "/fleet-simulations", "get", &list);
    let list = list.json();
    assert_eq!(list["total"], 1);
    assert_eq!(list["items"][0]["summary"], summary);
    assert_eq!(list["items"][0]["cluster_run"], json!(id));
    let other = req("GET", "/fleet-simulations?cluster_run=nope")
        .send(server.addr)
        .json();
    assert_eq!(other["total"], 0);
    let one = req("GET", &format!("/fleet-simulations/{}", stored.id)).send(server.addr);
    assert_eq!(one.status, 200);
    check_response(&doc, "/fleet-simulations/{id}", "get", &one);
    let missing = "00000000-0000-0000-0000-000000000000";
    assert_eq!(
        req("GET", &format!("/fleet-simulations/{missing}"))
            .send(server.addr)
            .status,
        404
    );
    let r = req("GET", "/fleet-simulations?colour=red").send(server.addr);
    assert_eq!(r.status, 400);
}

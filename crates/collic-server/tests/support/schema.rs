//! A subset-of-JSON-Schema validator for responses against api/openapi.yaml,
//! shared by the integration test files.

use serde_json::Value;

use super::http::Response;

/// The OpenAPI document.
pub fn openapi_doc() -> Value {
    serde_yaml::from_str(collic_server::OPENAPI_YAML).expect("api/openapi.yaml parses")
}

fn resolve<'a>(doc: &'a Value, schema: &'a Value) -> &'a Value {
    match schema.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let ptr = r.strip_prefix('#').expect("local $ref");
            resolve(
                doc,
                doc.pointer(ptr)
                    .unwrap_or_else(|| panic!("dangling $ref {r}")),
            )
        }
        None => schema,
    }
}

fn type_ok(t: &str, v: &Value) -> bool {
    match t {
        "null" => v.is_null(),
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        "integer" => v.is_i64() || v.is_u64(),
        "number" => v.is_number(),
        other => panic!("unknown schema type {other}"),
    }
}

/// Validates `v` against a subset of JSON Schema (what api/openapi.yaml uses).
fn validate(doc: &Value, schema: &Value, v: &Value, path: &str, errors: &mut Vec<String>) {
    let schema = resolve(doc, schema);
    if let Some(alts) = schema
        .get("oneOf")
        .or_else(|| schema.get("anyOf"))
        .and_then(Value::as_array)
    {
        let ok = alts.iter().any(|alt| {
            let mut e = Vec::new();
            validate(doc, alt, v, path, &mut e);
            e.is_empty()
        });
        if !ok {
            errors.push(format!("{path}: matches none of oneOf/anyOf"));
        }
        return;
    }
    if let Some(all) = schema.get("allOf").and_then(Value::as_array) {
        for s in all {
            validate(doc, s, v, path, errors);
        }
    }
    match schema.get("type") {
        Some(Value::String(t)) if !type_ok(t, v) => {
            errors.push(format!("{path}: expected {t}, got {v}"));
            return;
        }
        Some(Value::Array(ts)) if !ts.iter().filter_map(Value::as_str).any(|t| type_ok(t, v)) => {
            errors.push(format!("{path}: expected one of {ts:?}, got {v}"));
            return;
        }
        _ => {}
    }
    if let Some(e) = schema.get("enum").and_then(Value::as_array) {
        if !e.contains(v) {
            errors.push(format!("{path}: {v} not in enum {e:?}"));
        }
    }
    if let Some(obj) = v.as_object() {
        for r in schema
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let key = r.as_str().unwrap_or_default();
            if !obj.contains_key(key) {
                errors.push(format!("{path}: missing required {key}"));
            }
        }
        let props = schema.get("properties").and_then(Value::as_object);
        for (k, val) in obj {
            match props.and_then(|p| p.get(k)) {
                Some(s) => validate(doc, s, val, &format!("{path}/{k}"), errors),
                None => match schema.get("additionalProperties") {
                    Some(Value::Bool(false)) => {
                        errors.push(format!("{path}: undocumented property {k}"))
                    }
                    Some(s @ Value::Object(_)) => {
                        validate(doc, s, val, &format!("{path}/{k}"), errors)
                    }
                    _ => {}
                },
            }
        }
    }
    if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
        for (i, x) in arr.iter().enumerate() {
            validate(doc, items, x, &format!("{path}/{i}"), errors);
        }
    }
}

/// Checks a response against the document's schema for (path template, method, status).
pub fn check_response(doc: &Value, template: &str, method: &str, r: &Response) {
    let op = doc["paths"][template][method].clone();
    assert!(
        op.is_object(),
        "{method} {template} not in api/openapi.yaml"
    );
    let status = r.status.to_string();
    let resp = op["responses"]
        .get(&status)
        .or_else(|| op["responses"].get("default"))
        .unwrap_or_else(|| panic!("{method} {template}: status {status} not documented"));
    let resp = resolve(doc, resp);
    let content = &resp["content"];
    let ctype = r
        .header("content-type")
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .to_string();
    let media = content.get(&ctype).unwrap_or_else(|| {
        panic!("{method} {template} {status}: content type {ctype} not documented")
    });
    if ctype.ends_with("json") {
        let mut errors = Vec::new();
        validate(doc, &media["schema"], &r.json(), "", &mut errors);
        assert!(
            errors.is_empty(),
            "{method} {template} {status}: {errors:#?}\nbody: {}",
            r.text()
        );
    }
}

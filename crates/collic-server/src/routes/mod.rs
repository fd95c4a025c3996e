//! The router. The route table is the single list both [`app`] and
//! [`routes`] are built from, so the OpenAPI test compares the document with
//! the routes the server really has. One module per resource holds its
//! handlers; `layers` the layers every request passes.

mod calibrations;
mod campaign_files;
mod campaigns;
mod catalog;
mod layers;
mod operations;
mod parameter_sets;
mod simulations;
mod subjects;

use std::time::Duration;

use axum::extract::DefaultBodyLimit;
use axum::handler::Handler;
use axum::http::{header, HeaderValue, Method};
use axum::middleware;
use axum::response::IntoResponse;
use axum::routing::{get, post, MethodRouter};
use axum::Router;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};

use crate::clusters;
use crate::error::ApiError;
use crate::AppState;

pub(crate) use campaigns::settle_job;

/// One route: path (OpenAPI/axum `{param}` form), method, handler.
type Route = (&'static str, Method, MethodRouter<AppState>);

/// A `GET` route: the method and the method router come from one place.
fn get_route<H, T>(path: &'static str, handler: H) -> Route
where
    H: Handler<T, AppState>,
    T: 'static,
{
    (path, Method::GET, get(handler))
}

/// A `POST` route: the method and the method router come from one place.
fn post_route<H, T>(path: &'static str, handler: H) -> Route
where
    H: Handler<T, AppState>,
    T: 'static,
{
    (path, Method::POST, post(handler))
}

fn route_table() -> Vec<Route> {
    vec![
        post_route("/calibrations", calibrations::create_calibration),
        get_route("/calibrations", calibrations::list_calibrations),
        get_route("/calibrations/{id}", calibrations::get_calibration),
        get_route(
            "/calibrations/{id}/events",
            calibrations::calibration_events,
        ),
        get_route(
            "/calibrations/{id}/history",
            calibrations::calibration_history,
        ),
        post_route(
            "/calibrations/{id}/cancel",
            calibrations::cancel_calibration,
        ),
        post_route("/campaigns", campaigns::create_campaign),
        get_route("/campaigns", campaigns::list_campaigns),
        get_route("/campaigns/{id}", campaigns::get_campaign),
        get_route("/subjects", subjects::list_subjects),
        get_route("/subjects/{id}", subjects::get_subject),
        get_route("/parameter-sets", parameter_sets::list_parameter_sets),
        post_route("/parameter-sets", parameter_sets::import_parameter_set),
        get_route("/parameter-sets/{id}", parameter_sets::get_parameter_set),
        post_route("/clusters", clusters::create_cluster_run),
        get_route("/clusters", clusters::list_cluster_runs),
        get_route("/clusters/export", clusters::export_fleet),
        get_route("/clusters/{id}", clusters::get_cluster_run),
        get_route("/fleet-simulations", clusters::list_fleet_simulations),
        get_route("/fleet-simulations/{id}", clusters::get_fleet_simulation),
        get_route("/models", catalog::list_models),
        get_route("/scenarios", catalog::list_scenarios),
        get_route("/controllers", catalog::list_controllers),
        post_route("/simulations", simulations::simulate),
        get_route("/healthz", operations::healthz),
        get_route("/metrics", operations::metrics),
        get_route("/openapi.json", operations::openapi),
    ]
}

/// Every (method, path) the router serves, paths in OpenAPI/axum `{param}` form.
pub fn routes() -> Vec<(Method, &'static str)> {
    route_table().into_iter().map(|(p, m, _)| (m, p)).collect()
}

/// Builds the service's router over `state`: routes, bearer-token check on
/// mutating routes, CORS, body limit, latency metrics, problem+json for every
/// error (including axum's own rejections and panics).
pub fn app(state: AppState) -> Router {
    let mut router = Router::new();
    for (path, _, method_router) in route_table() {
        router = router.route(path, method_router);
    }
    // The dashboard (not API routes: not in the route table or the OpenAPI document).
    let router = router.merge(crate::dashboard::router());
    let cors = cors_layer(&state.inner.cors_origins);
    let router = router
        .fallback(layers::no_route)
        .method_not_allowed_fallback(layers::method_not_allowed)
        .layer(DefaultBodyLimit::max(state.inner.limits.body_limit))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            layers::require_token,
        ));
    let router = match cors {
        Some(cors) => router.layer(cors),
        None => router,
    };
    router
        .layer(middleware::from_fn_with_state(
            state.clone(),
            layers::record_metrics,
        ))
        .layer(middleware::from_fn(layers::problem_for_errors))
        .layer(CatchPanicLayer::custom(
            |_panic: Box<dyn std::any::Any + Send>| {
                ApiError::internal("handler panicked").into_response()
            },
        ))
        .with_state(state)
}

fn cors_layer(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST])
            .allow_headers([
                header::CONTENT_TYPE,
                header::AUTHORIZATION,
                "idempotency-key".parse().unwrap_or(header::ACCEPT),
            ])
            .max_age(Duration::from_secs(600)),
    )
}

//! The pages' files, compiled into the binary: nothing is fetched from elsewhere.

use axum::extract::Path;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

const INDEX: &str = include_str!("../assets/index.html");

/// `(name, content type, content)` of every file under `/assets/`.
const FILES: [(&str, &str, &str); 3] = [
    ("app.js", "text/javascript; charset=utf-8", include_str!("../assets/app.js")),
    ("chart.js", "text/javascript; charset=utf-8", include_str!("../assets/chart.js")),
    ("style.css", "text/css; charset=utf-8", include_str!("../assets/style.css")),
];

/// A page or asset: its content type and bytes.
type Page = Response;

fn page(content_type: &'static str, body: &'static [u8]) -> Page {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

pub(crate) async fn index() -> Page {
    page("text/html; charset=utf-8", INDEX.as_bytes())
}

pub(crate) async fn asset(Path(file): Path<String>) -> Page {
    match FILES.iter().find(|(name, _, _)| *name == file) {
        Some((_, content_type, body)) => page(content_type, body.as_bytes()),
        None => (StatusCode::NOT_FOUND, format!("no asset {file}")).into_response(),
    }
}

//! The operator's page (`web-client/`): ES modules with no build step, read from the source
//! folder in debug builds (edit and reload) and embedded in release builds (one binary to ship).

use axum::http::{StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};

#[derive(rust_embed::RustEmbed)]
#[folder = "../web-client/"]
#[include = "index.html"]
#[include = "style.css"]
#[include = "src/*.js"]
struct Files;

/// Answers `GET /` and the page's files; anything else is a 404.
pub async fn serve(uri: Uri) -> Response {
    let path = uri.path().trim_start_matches('/');
    let path = if path.is_empty() { "index.html" } else { path };
    match Files::get(path) {
        Some(file) => (
            [
                (header::CONTENT_TYPE, file.metadata.mimetype().to_owned()),
                // The page is small and changes with the server: always revalidate.
                (header::CACHE_CONTROL, "no-cache".to_owned()),
            ],
            file.data,
        )
            .into_response(),
        None => (
            StatusCode::NOT_FOUND,
            axum::Json(serde_json::json!({ "error": format!("no such page or endpoint: /{path}") })),
        )
            .into_response(),
    }
}

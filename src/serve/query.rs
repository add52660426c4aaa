//! Query strings, read by hand so that every mistake gets the JSON 400 that names the
//! parameter (axum's `Query` answers in plain text): unknown names, repeats, values that are
//! not numbers, and limits.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;

use super::state::{clip, ApiError};
use super::store::{parse_time, ListFilter, Page, Status, MAX_PAGE};

/// The decoded `name=value` pairs of a query string, taken one by one; [`Params::finish`]
/// refuses any left over.
#[derive(Debug, Default)]
pub struct Params {
    pairs: Vec<(String, String)>,
    known: Vec<&'static str>,
}

impl<S: Send + Sync> FromRequestParts<S> for Params {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        Params::parse(parts.uri.query().unwrap_or(""))
    }
}

impl Params {
    /// Decodes a query string (`application/x-www-form-urlencoded`).
    pub fn parse(query: &str) -> Result<Params, ApiError> {
        let pairs: Vec<(String, String)> = serde_urlencoded::from_str(query)
            .map_err(|e| ApiError::bad(format!("malformed query string: {e}")))?;
        Ok(Params {
            pairs,
            known: Vec::new(),
        })
    }

    /// The value of `name` (empty values count as absent); a repeat is an error.
    pub fn text(&mut self, name: &'static str) -> Result<Option<String>, ApiError> {
        self.known.push(name);
        let mut found: Option<String> = None;
        for (k, v) in &self.pairs {
            if k == name {
                if found.is_some() {
                    return Err(ApiError::bad_field(
                        name,
                        format!("query parameter '{name}' is given twice"),
                    ));
                }
                found = Some(v.clone());
            }
        }
        Ok(found.filter(|v| !v.trim().is_empty()))
    }

    /// A number.
    pub fn f64(&mut self, name: &'static str) -> Result<Option<f64>, ApiError> {
        match self.text(name)? {
            None => Ok(None),
            Some(v) => match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(Some(x)),
                _ => Err(ApiError::bad_field(
                    name,
                    format!("{name}={}: not a finite number", clip(&v)),
                )),
            },
        }
    }

    /// A whole number from 0 to `max`.
    pub fn count(&mut self, name: &'static str, max: usize) -> Result<Option<usize>, ApiError> {
        match self.text(name)? {
            None => Ok(None),
            Some(v) => match v.trim().parse::<usize>() {
                Ok(n) if n <= max => Ok(Some(n)),
                _ => Err(ApiError::bad_field(
                    name,
                    format!("{name}={}: not a whole number from 0 to {max}", clip(&v)),
                )),
            },
        }
    }

    /// Fails on a parameter no `text`/`f64`/`count` call asked for.
    pub fn finish(self) -> Result<(), ApiError> {
        for (k, _) in &self.pairs {
            if !self.known.contains(&k.as_str()) {
                let mut known = self.known.clone();
                known.sort();
                known.dedup();
                return Err(ApiError::bad_field(
                    k,
                    format!(
                        "unknown query parameter '{}' (this request takes {})",
                        clip(k),
                        if known.is_empty() {
                            "none".to_string()
                        } else {
                            known.join(", ")
                        }
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The list's filters: `part`, `material`, `since`, `status`.
    pub fn filter(&mut self) -> Result<ListFilter, ApiError> {
        let part = self.text("part")?;
        let material = self.text("material")?;
        let since = match self.text("since")? {
            Some(t) => Some(parse_time(&t).ok_or_else(|| {
                ApiError::bad_field(
                    "since",
                    format!(
                        "since={}: not a date (YYYY-MM-DD, YYYY-MM-DDTHH:MM:SSZ or Unix seconds)",
                        clip(&t)
                    ),
                )
            })?),
            None => None,
        };
        let status = match self.text("status")? {
            None => None,
            Some(s) => Some(Status::parse(s.trim()).ok_or_else(|| {
                ApiError::bad_field(
                    "status",
                    format!(
                        "status={}: not one of queued, running, done, failed",
                        clip(&s)
                    ),
                )
            })?),
        };
        Ok(ListFilter {
            part: part.map(|s| s.trim().to_string()),
            material: material.map(|s| s.trim().to_string()),
            since,
            status,
        })
    }

    /// The page: `limit` (1 to 1000, default 100) and `offset`.
    pub fn page(&mut self) -> Result<Page, ApiError> {
        let limit = self.count("limit", MAX_PAGE)?;
        if limit == Some(0) {
            return Err(ApiError::bad_field(
                "limit",
                format!("limit=0: not a whole number from 1 to {MAX_PAGE}"),
            ));
        }
        let offset = self.count("offset", usize::MAX >> 1)?;
        let d = Page::default();
        Ok(Page {
            limit: limit.unwrap_or(d.limit),
            offset: offset.unwrap_or(0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_malformed_parameter_is_named() {
        let field = |q: &str| -> Option<String> {
            let mut p = Params::parse(q).unwrap();
            let r = p.filter().and_then(|_| p.page()).and_then(|_| p.finish());
            r.err().and_then(|e| e.field)
        };
        assert_eq!(field("limit=abc").as_deref(), Some("limit"));
        assert_eq!(field("limit=0").as_deref(), Some("limit"));
        assert_eq!(field("limit=1001").as_deref(), Some("limit"));
        assert_eq!(field("offset=-1").as_deref(), Some("offset"));
        assert_eq!(field("since=yesterday").as_deref(), Some("since"));
        assert_eq!(field("status=sleeping").as_deref(), Some("status"));
        assert_eq!(field("part=a&part=b").as_deref(), Some("part"));
        assert_eq!(field("colour=red").as_deref(), Some("colour"));
        assert_eq!(
            field("part=tensile-bar&limit=5&offset=10&status=done"),
            None
        );
        assert_eq!(field(""), None);
        let mut p = Params::parse("part=a%20b&limit=7").unwrap();
        assert_eq!(p.filter().unwrap().part.as_deref(), Some("a b"));
        assert_eq!(
            p.page().unwrap(),
            Page {
                limit: 7,
                offset: 0
            }
        );
        let mut p = Params::parse("tolerance=nan").unwrap();
        assert_eq!(
            p.f64("tolerance").unwrap_err().field.as_deref(),
            Some("tolerance")
        );
    }
}

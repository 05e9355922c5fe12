//! Query-string parsing with errors that name the request, the parameter and what was expected,
//! and the region selection (a [`voltile_ops::Selection`] of a dataset) shared by every data
//! endpoint.

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use axum::extract::Query;
use axum::http::{Method, Uri};
use std::collections::HashMap;
use std::str::FromStr;
use voltile_core::Region;
use voltile_ops::Selection;
use voltile_store::Dataset;

/// The query parameters of one request.
#[derive(Debug)]
pub struct Params {
    pub what: String,
    map: HashMap<String, String>,
}

impl Params {
    pub fn parse(method: &Method, uri: &Uri) -> ApiResult<Params> {
        let what = format!("{method} {}", uri.path());
        let map = match Query::<HashMap<String, String>>::try_from_uri(uri) {
            Ok(Query(m)) => m,
            Err(e) => {
                return Err(ServerError::BadRequest(format!(
                    "{what}: malformed query string: {e}"
                )));
            }
        };
        Ok(Params { what, map })
    }

    pub fn str(&self, name: &str) -> Option<&str> {
        self.map
            .get(name)
            .map(|s| s.as_str())
            .filter(|s| !s.is_empty())
    }

    pub fn get<T: FromStr>(&self, name: &str, expected: &str) -> ApiResult<Option<T>> {
        match self.str(name) {
            None => Ok(None),
            Some(s) => s.trim().parse::<T>().map(Some).map_err(|_| {
                ServerError::BadRequest(format!(
                    "{}: parameter {name}={s:?} is not {expected}",
                    self.what
                ))
            }),
        }
    }

    /// A finite number.
    pub fn f64(&self, name: &str) -> ApiResult<Option<f64>> {
        let v: Option<f64> = self.get(name, "a number")?;
        if let Some(x) = v
            && !x.is_finite()
        {
            return Err(self.bad(format!("parameter {name}={x} must be finite")));
        }
        Ok(v)
    }

    /// A whole number within `range`, if given.
    pub fn int_in<T>(&self, name: &str, range: std::ops::RangeInclusive<T>) -> ApiResult<Option<T>>
    where
        T: FromStr + PartialOrd + std::fmt::Display,
    {
        let v: Option<T> = self.get(name, "a whole number")?;
        match v {
            Some(v) if !range.contains(&v) => Err(self.bad(format!(
                "parameter {name}={v} is outside {}..={}",
                range.start(),
                range.end()
            ))),
            v => Ok(v),
        }
    }

    /// A whole number within `range`, `default` when not given.
    pub fn usize_in(
        &self,
        name: &str,
        default: usize,
        range: std::ops::RangeInclusive<usize>,
    ) -> ApiResult<usize> {
        Ok(self.int_in(name, range)?.unwrap_or(default))
    }

    /// One of `choices` (the first is the default).
    pub fn choice<'a>(&self, name: &str, choices: &[&'a str]) -> ApiResult<&'a str> {
        match self.str(name) {
            None => Ok(choices[0]),
            Some(s) => choices
                .iter()
                .find(|c| c.eq_ignore_ascii_case(s))
                .copied()
                .ok_or_else(|| {
                    self.bad(format!(
                        "parameter {name}={s:?} is not one of {}",
                        choices.join(", ")
                    ))
                }),
        }
    }

    /// `N` comma-separated values (`x,y,z`, `lo,hi`), if given; 400 naming `expected` when
    /// there are not exactly `N` or one does not parse. White space around each is ignored.
    pub fn list<T: FromStr, const N: usize>(
        &self,
        name: &str,
        expected: &str,
    ) -> ApiResult<Option<[T; N]>> {
        let Some(s) = self.str(name) else {
            return Ok(None);
        };
        let malformed = || self.bad(format!("parameter {name}={s:?} is not {expected}"));
        let values: Vec<T> = s
            .split(',')
            .map(|x| x.trim().parse::<T>())
            .collect::<Result<_, _>>()
            .map_err(|_| malformed())?;
        values.try_into().map(Some).map_err(|_| malformed())
    }

    pub fn bad(&self, why: String) -> ServerError {
        ServerError::BadRequest(format!("{}: {why}", self.what))
    }

    /// The `region` parameter, `x0,y0,z0:x1,y1,z1`: 400 when malformed, 422 when empty.
    pub fn region(&self) -> ApiResult<Option<Region>> {
        let Some(s) = self.str("region") else {
            return Ok(None);
        };
        let r = Region::parse_corners(s).map_err(|e| {
            self.bad(format!(
                "parameter region={s:?}: {e} (expected x0,y0,z0:x1,y1,z1)"
            ))
        })?;
        if r.is_empty() {
            return Err(ServerError::Unprocessable(format!(
                "{}: region {s:?} is empty: max must exceed min on every axis",
                self.what
            )));
        }
        Ok(Some(r))
    }
}

/// Handlers take `p: Params` as an extractor: the one place a query string is parsed.
impl<S: Send + Sync> axum::extract::FromRequestParts<S> for Params {
    type Rejection = ServerError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _state: &S,
    ) -> Result<Self, Self::Rejection> {
        Params::parse(&parts.method, &parts.uri)
    }
}

/// Resolves `level` (default 0), `t` and `region` (default: the whole level) of dataset
/// `name` for a region read, checked against the level's extent and the region limit.
pub fn selection(app: &AppState, p: &Params, name: &str) -> ApiResult<(Dataset, Selection)> {
    let ds = app
        .store
        .dataset(name)
        .map_err(|e| ServerError::from_store(&p.what, e))?;
    let info = ds.info();
    let nlevels = info.levels.len();
    let t: u64 = p.get("t", "a whole number")?.unwrap_or(0);
    if t >= info.time_steps {
        return Err(ServerError::Unprocessable(format!(
            "{}: time step t={t} does not exist (dataset {name:?} has {} time steps, 0..{})",
            p.what, info.time_steps, info.time_steps
        )));
    }
    let level_param: Option<usize> = p.get("level", "a whole number")?;
    let region_param = p.region()?;
    let limit = app.limits.max_region_voxels;
    let level = match level_param {
        Some(l) => {
            if l >= nlevels {
                return Err(ServerError::Unprocessable(format!(
                    "{}: level {l} does not exist (dataset {name:?} has {nlevels} levels, 0..{})",
                    p.what,
                    nlevels.saturating_sub(1)
                )));
            }
            l
        }
        None => 0,
    };
    let dims = info.levels[level].dims;
    let region = region_param.unwrap_or_else(|| dims.full_region());
    let d = dims.to_array();
    if region.is_empty() || (0..3).any(|a| region.max[a] > d[a]) {
        return Err(ServerError::Unprocessable(format!(
            "{}: region {region} is outside dataset {name:?} at level {level}, which is {dims} \
             (valid regions lie within 0,0,0:{},{},{})",
            p.what, d[0], d[1], d[2]
        )));
    }
    if region.voxels() > limit {
        return Err(ServerError::TooLarge(format!(
            "{}: region {region} has {} voxels, more than the limit of {limit} \
             (max_region_voxels); ask for a smaller region or a coarser level",
            p.what,
            region.voxels()
        )));
    }
    Ok((ds, Selection { level, t, region }))
}

//! `etclip failures`: why a run's episodes failed, grouped so that the next cap on a policy shows at once.
//! Each failed episode counts once, by its first refused step (action, reason, the class it aimed at), or,
//! when nothing was refused, by how it ended (a stop with the goal unmet, max_steps).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use crate::env::type_of;
use crate::eval::{EpisodeResult, Status};

#[derive(Debug, Clone, clap::Args)]
pub struct FailuresArgs {
    /// Run folders (each with a results.jsonl); their failures are counted together.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Classes listed per group.
    #[arg(long, default_value_t = 8)]
    pub top: usize,
    /// Print the breakdown as JSON instead of Markdown.
    #[arg(long)]
    pub json: bool,
}

/// One group: episodes whose first failure shares action and reason.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Group {
    /// The refused action, or how the episode ended when nothing was refused.
    pub action: String,
    /// THOR's or the env's message with objectIds and classes written as X.
    pub reason: String,
    pub episodes: usize,
    /// Episodes per aimed class, most first.
    pub classes: Vec<(String, usize)>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Breakdown {
    pub episodes: usize,
    pub failed: usize,
    pub errored: usize,
    /// Largest first.
    pub groups: Vec<Group>,
}

/// Splits a results line's `first_failure` ("t=<step> <action> <objectId>: <reason>") into
/// (action, reason template, class).
pub fn first_refusal(first_failure: &str) -> (String, String, Option<String>) {
    let (head, reason) = first_failure.split_once(": ").unwrap_or((first_failure, ""));
    let mut words = head.split_whitespace().skip(1);
    let action = words.next().unwrap_or("?").to_string();
    let mut class = words.next().map(|id| type_of(id).to_string());
    let mut template = Vec::new();
    let mut after_class = false;
    for w in reason.split(' ') {
        if w.contains('|') {
            class.get_or_insert_with(|| type_of(w).to_string());
            template.push("X");
        } else if after_class {
            class.get_or_insert_with(|| w.to_string());
            template.push("X");
        } else {
            template.push(w);
        }
        after_class = w == "class";
    }
    (action, template.join(" "), class)
}

pub fn breakdown(results: &[EpisodeResult]) -> Breakdown {
    let mut groups: BTreeMap<(String, String), BTreeMap<String, usize>> = BTreeMap::new();
    let (mut failed, mut errored) = (0, 0);
    for r in results {
        if r.status == Status::Error {
            errored += 1;
        }
        if r.score.success {
            continue;
        }
        failed += 1;
        let (action, reason, class) = match (&r.first_failure, r.status) {
            (_, Status::Error) => ("error".into(), r.error.clone().unwrap_or_default(), None),
            (Some(f), _) => first_refusal(f),
            (None, _) => {
                let end = r.end.map_or("no end".into(), |e| format!("{e:?}").to_lowercase());
                (format!("(nothing refused: {end})"), "goal not met".into(), None)
            }
        };
        *groups.entry((action, reason)).or_default().entry(class.unwrap_or_else(|| "-".into())).or_default() += 1;
    }
    let mut groups: Vec<Group> = groups
        .into_iter()
        .map(|((action, reason), classes)| {
            let mut classes: Vec<(String, usize)> = classes.into_iter().collect();
            classes.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
            Group { action, reason, episodes: classes.iter().map(|c| c.1).sum(), classes }
        })
        .collect();
    groups.sort_by(|a, b| b.episodes.cmp(&a.episodes));
    Breakdown { episodes: results.len(), failed, errored, groups }
}

impl Breakdown {
    pub fn markdown(&self, top: usize) -> String {
        let mut s = format!(
            "{}, {} failed ({} errored); first failure of each:\n\n| episodes | action | reason | classes |\n|---:|---|---|---|\n",
            crate::report::count(self.episodes, "episode"),
            self.failed,
            self.errored
        );
        for g in &self.groups {
            let mut classes: Vec<String> = g.classes.iter().take(top).map(|(c, n)| format!("{c} {n}")).collect();
            if g.classes.len() > top {
                classes.push("...".into());
            }
            s += &format!("| {} | {} | {} | {} |\n", g.episodes, g.action, g.reason.replace('|', "\\|"), classes.join(", "));
        }
        s
    }
}

pub fn command(args: &FailuresArgs) -> Result<String> {
    let mut results = Vec::new();
    for d in &args.dirs {
        let rs = crate::report::read_results(d)?;
        anyhow::ensure!(!rs.is_empty(), "{}: no results.jsonl with results in it", d.display());
        results.extend(rs);
    }
    let b = breakdown(&results);
    Ok(if args.json { serde_json::to_string_pretty(&b)? + "\n" } else { b.markdown(args.top) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_group_by_action_and_reason_with_the_class_apart() {
        assert_eq!(
            first_refusal("t=12 PickupObject : no visible instance of class Cloth"),
            ("PickupObject".into(), "no visible instance of class X".into(), Some("Cloth".into()))
        );
        assert_eq!(
            first_refusal("t=22 OpenObject Drawer|+02.99|+00.34|+00.37: Drawer|+02.99|+00.34|+00.37 is not visible"),
            ("OpenObject".into(), "X is not visible".into(), Some("Drawer".into()))
        );
        assert_eq!(first_refusal("t=3 MoveAhead_25: blocked"), ("MoveAhead_25".into(), "blocked".into(), None));
        assert_eq!(
            first_refusal("t=3 PutObject : Bad interact mask. Couldn't locate target object"),
            ("PutObject".into(), "Bad interact mask. Couldn't locate target object".into(), None)
        );
    }
}

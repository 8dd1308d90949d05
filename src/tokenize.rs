//! Language: revtok-style tokenisation and the word vocabulary built from the train split.
//!
//! E.T. (alfred/data/preprocessor.py) lower-cases and tokenises with revtok, which splits punctuation off
//! words; the instruction becomes `goal <<goal>> instr_1 <<instr>> ... instr_n <<instr>> <<stop>>`.
//! Unknown words map to `<<pad>>` (index 0), as E.T. does for splits outside its vocabulary.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::episode::Episode;

/// Special tokens, first in every vocabulary (E.T.'s human.vocab order, then the markers it appends).
pub const SPECIALS: [&str; 6] = ["<<pad>>", "<<seg>>", "<<goal>>", "<<mask>>", "<<instr>>", "<<stop>>"];

/// Lower-case words and single punctuation marks.
pub fn tokenize(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    for c in text.chars().flat_map(char::to_lowercase) {
        if c.is_alphanumeric() {
            word.push(c);
            continue;
        }
        if !word.is_empty() {
            out.push(std::mem::take(&mut word));
        }
        if !c.is_whitespace() {
            out.push(c.to_string());
        }
    }
    if !word.is_empty() {
        out.push(word);
    }
    out
}

/// The token sequence E.T. feeds for one annotation.
pub fn episode_tokens(episode: &Episode) -> Vec<String> {
    let mut toks = tokenize(episode.goal());
    toks.push("<<goal>>".into());
    for instr in episode.instructions() {
        toks.extend(tokenize(instr));
        toks.push("<<instr>>".into());
    }
    toks.push("<<stop>>".into());
    toks
}

/// Word list with an index; serialised as the plain list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "Vec<String>", into = "Vec<String>")]
pub struct WordVocab {
    words: Vec<String>,
    index: HashMap<String, u32>,
}

impl From<Vec<String>> for WordVocab {
    fn from(words: Vec<String>) -> Self {
        let index = words.iter().enumerate().map(|(i, w)| (w.clone(), i as u32)).collect();
        Self { words, index }
    }
}

impl From<WordVocab> for Vec<String> {
    fn from(v: WordVocab) -> Self {
        v.words
    }
}

impl WordVocab {
    /// Specials, then every word of the episodes in order of first appearance (deterministic).
    pub fn build<'a>(episodes: impl IntoIterator<Item = &'a Episode>) -> Self {
        let mut words: Vec<String> = SPECIALS.iter().map(|s| s.to_string()).collect();
        let mut seen: std::collections::HashSet<String> = words.iter().cloned().collect();
        for ep in episodes {
            for tok in episode_tokens(ep) {
                if seen.insert(tok.clone()) {
                    words.push(tok);
                }
            }
        }
        words.into()
    }

    pub fn len(&self) -> usize {
        self.words.len()
    }

    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    pub fn words(&self) -> &[String] {
        &self.words
    }

    /// Ids of an episode's instruction; unknown words become `<<pad>>` (0).
    pub fn encode(&self, episode: &Episode) -> Vec<u32> {
        self.encode_tokens(&episode_tokens(episode))
    }

    /// Ids of tokens; unknown ones become `<<pad>>` (0).
    pub fn encode_tokens(&self, tokens: &[String]) -> Vec<u32> {
        tokens.iter().map(|t| self.index.get(t).copied().unwrap_or(0)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_punctuation_and_lowercases() {
        assert_eq!(
            tokenize("Pick up the Alarm-clock, then turn  it on."),
            ["pick", "up", "the", "alarm", "-", "clock", ",", "then", "turn", "it", "on", "."]
        );
        assert_eq!(tokenize("don't"), ["don", "'", "t"]);
    }
}

//! Captions of stub renders, the stand-in for CLIP's web captions: which objects the instance masks show,
//! named in words richer than ALFRED's instructions (synonyms), with what the renderer varies: the colour
//! the object shows (its instance pixels' mean, shading included), its surface finish (the class's pattern
//! in sim_bridge/render.py `STYLES`, read from the renderer itself), how big it looks and where it is.
//! Captions are drawn anew each time a shot is used, so CLIP sees many phrasings of one picture.

use std::collections::HashMap;

use crate::nn::Rng;
use crate::sim::{Frame, InstanceMap};
use crate::vocab::object_id_class;
use crate::vocab::vocab;

/// Pixels an instance needs to be described (as the backbone's labels: frames.rs).
pub const MIN_PIXELS: usize = 30;

/// Other names for object classes (beside the class name split into words, the zero-shot word).
const SYNONYMS: &[(&str, &[&str])] = &[
    ("AlarmClock", &["clock", "alarm"]),
    ("ArmChair", &["armchair", "easy chair"]),
    ("BaseballBat", &["bat", "wooden bat"]),
    ("BasketBall", &["basketball", "ball"]),
    ("Bathtub", &["tub", "bath"]),
    ("Book", &["novel", "hardcover"]),
    ("Bowl", &["dish bowl"]),
    ("Box", &["cardboard box", "carton"]),
    ("Bread", &["loaf", "loaf of bread"]),
    ("ButterKnife", &["table knife", "dinner knife"]),
    ("CD", &["compact disc", "disc"]),
    ("Cabinet", &["cupboard"]),
    ("Candle", &["wax candle"]),
    ("Cart", &["trolley"]),
    ("CellPhone", &["phone", "smartphone", "mobile"]),
    ("Cloth", &["rag", "washcloth"]),
    ("CoffeeMachine", &["coffee maker", "espresso machine"]),
    ("CoffeeTable", &["low table"]),
    ("CounterTop", &["counter", "worktop", "countertop"]),
    ("CreditCard", &["card", "bank card"]),
    ("Cup", &["glass", "tumbler"]),
    ("Desk", &["writing desk", "work desk"]),
    ("DeskLamp", &["reading lamp", "table lamp"]),
    ("DiningTable", &["table", "kitchen table"]),
    ("DishSponge", &["sponge", "scrubber"]),
    ("Drawer", &["drawers"]),
    ("Dresser", &["chest of drawers", "bureau"]),
    ("Faucet", &["tap", "spigot"]),
    ("FloorLamp", &["standing lamp", "lamp"]),
    ("Fridge", &["refrigerator", "icebox"]),
    ("GarbageCan", &["trash can", "bin", "wastebasket"]),
    ("Glassbottle", &["glass bottle", "bottle"]),
    ("HandTowel", &["towel"]),
    ("Kettle", &["teakettle", "teapot"]),
    ("KeyChain", &["keys", "key ring"]),
    ("Knife", &["kitchen knife", "chef knife"]),
    ("Ladle", &["soup ladle", "scoop"]),
    ("Laptop", &["notebook computer", "computer"]),
    ("Lettuce", &["head of lettuce", "salad"]),
    ("Microwave", &["microwave oven"]),
    ("Mug", &["coffee mug", "cup of coffee"]),
    ("Newspaper", &["paper", "daily paper"]),
    ("Ottoman", &["footstool", "pouf"]),
    ("Pan", &["frying pan", "skillet"]),
    ("Pen", &["ballpoint", "ink pen"]),
    ("PepperShaker", &["pepper pot", "pepper mill"]),
    ("Pillow", &["cushion"]),
    ("Plate", &["dish", "dinner plate"]),
    ("Plunger", &["toilet plunger"]),
    ("Pot", &["cooking pot", "saucepan", "stockpot"]),
    ("RemoteControl", &["remote", "tv remote", "clicker"]),
    ("Safe", &["strongbox", "lockbox"]),
    ("SaltShaker", &["salt cellar", "salt"]),
    ("Shelf", &["shelves", "bookshelf"]),
    ("SideTable", &["end table", "nightstand"]),
    ("Sink", &["basin", "washbasin"]),
    ("SoapBar", &["soap", "bar of soap"]),
    ("SoapBottle", &["soap dispenser", "dish soap"]),
    ("Sofa", &["couch", "settee"]),
    ("Spatula", &["turner", "flipper"]),
    ("SprayBottle", &["spray", "spritzer"]),
    ("Statue", &["sculpture", "figurine"]),
    ("StoveBurner", &["burner", "hob", "stove"]),
    ("TVStand", &["tv stand", "media console"]),
    ("TennisRacket", &["racket", "racquet"]),
    ("TissueBox", &["tissues", "box of tissues"]),
    ("Toilet", &["loo", "commode"]),
    ("ToiletPaper", &["toilet roll", "loo roll"]),
    ("ToiletPaperHanger", &["roll holder", "paper holder"]),
    ("Vase", &["flower vase", "urn"]),
    ("Watch", &["wristwatch", "timepiece"]),
    ("WateringCan", &["watering pot", "sprinkling can"]),
    ("WineBottle", &["wine", "bottle of wine"]),
];

/// Named colours for an instance's mean pixel colour (nearest in RGB).
const COLOURS: &[(&str, [f32; 3])] = &[
    ("red", [190.0, 35.0, 35.0]),
    ("orange", [225.0, 120.0, 35.0]),
    ("yellow", [230.0, 205.0, 55.0]),
    ("green", [70.0, 155.0, 70.0]),
    ("teal", [90.0, 170.0, 170.0]),
    ("blue", [55.0, 95.0, 190.0]),
    ("purple", [110.0, 60.0, 150.0]),
    ("pink", [230.0, 140.0, 180.0]),
    ("brown", [130.0, 85.0, 50.0]),
    ("tan", [200.0, 170.0, 120.0]),
    ("black", [30.0, 30.0, 32.0]),
    ("grey", [125.0, 125.0, 130.0]),
    ("silver", [190.0, 192.0, 200.0]),
    ("white", [240.0, 240.0, 235.0]),
];

/// Surface finishes, by sim_bridge/render.py pattern name.
const FINISHES: &[(&str, &[&str])] = &[
    ("hbands", &["banded", "horizontally striped"]),
    ("vstripes", &["striped", "vertically striped"]),
    ("checker", &["checkered", "plaid"]),
    ("frame", &["bordered", "framed"]),
    ("top", &["two tone", "capped"]),
    ("band", &["banded", "ringed"]),
    ("long", &["two tone", "handled"]),
    ("spots", &["spotted", "dotted"]),
    ("rings", &["ringed", "concentric"]),
    ("speckle", &["speckled", "granite"]),
    ("grid", &["gridded", "meshed"]),
    ("solid", &["plain", "smooth"]),
];

const PATTERN_NAMES: &str = "SOLID HBANDS VSTRIPES CHECKER FRAME TOP BAND LONG SPOTS RINGS SPECKLE GRID";

/// Caption openings.
const OPENINGS: &[&str] = &["a photo of", "a picture of", "a view of", "an image showing", "in this room there is"];
/// What a frame with no object in it shows.
const NOTHING: &[&str] = &["nothing", "an empty room", "a bare wall", "just the floor", "nothing in particular"];
/// The zero-shot prompt's opening and its "none" answer (a [`NOTHING`] phrase).
pub const PROMPT: &str = "a photo of";
pub const NONE_PHRASE: &str = "nothing";

/// One object as a shot shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    /// Index into the 82 object classes (never 0).
    pub class: usize,
    pub colour: &'static str,
    pub finish: Option<usize>,
    /// "small" / "large" by its share of the shot, or none.
    pub size: Option<&'static str>,
    /// "on the left" / "in the middle" / "on the right" (whole frames only).
    pub place: Option<&'static str>,
}

/// Per-class pattern names, read from the renderer (`STYLES`) once.
pub struct Finishes(HashMap<String, usize>);

impl Finishes {
    /// Ask the embedded interpreter (the stub simulator must have started) for each class's pattern.
    pub fn from_renderer() -> Result<Self, crate::sim::SimError> {
        let code = format!(
            "import json\nfrom sim_bridge import render as r\n\
             names = {{getattr(r, n): n.lower() for n in {PATTERN_NAMES:?}.split()}}\n\
             result = json.dumps({{k: names[v[3]] for k, v in r.STYLES.items()}})"
        );
        let text = crate::sim::eval_python(&code)?;
        let by_name: HashMap<String, String> =
            serde_json::from_str(&text).map_err(|e| crate::sim::SimError::Protocol(format!("render.STYLES: {e}")))?;
        let index = |p: &str| FINISHES.iter().position(|(n, _)| *n == p);
        Ok(Self(by_name.into_iter().filter_map(|(k, p)| Some((k, index(&p)?))).collect()))
    }

    fn of(&self, class: usize) -> Option<usize> {
        self.0.get(&vocab().object_classes[class]).copied()
    }
}

/// The zero-shot word of a class: its name split into lower-case words ("ButterKnife" -> "butter knife").
pub fn class_word(class: usize) -> String {
    let name = &vocab().object_classes[class];
    if name == "Glassbottle" {
        return "glass bottle".into();
    }
    let mut out = String::new();
    let chars: Vec<char> = name.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
        if i > 0 && c.is_uppercase() && (chars[i - 1].is_lowercase() || next_lower) {
            out.push(' ');
        }
        out.extend(c.to_lowercase());
    }
    out
}

fn synonyms(class: usize) -> &'static [&'static str] {
    let name = vocab().object_classes[class].as_str();
    SYNONYMS.iter().find(|(n, _)| *n == name).map_or(&[], |(_, s)| s)
}

/// Zero-shot prompts in object-class order: index 0 (E.T.'s `None`) "a photo of nothing", then one per class.
pub fn prompts() -> Vec<String> {
    let n = vocab().object_classes.len();
    let none = std::iter::once(format!("{PROMPT} {NONE_PHRASE}"));
    none.chain((1..n).map(|c| format!("{PROMPT} {}", with_article(&class_word(c))))).collect()
}

fn with_article(phrase: &str) -> String {
    let article = if phrase.starts_with(['a', 'e', 'i', 'o', 'u']) { "an" } else { "a" };
    format!("{article} {phrase}")
}

/// Every word a caption or prompt can hold (the word-level tokenizer's vocabulary).
pub fn caption_words() -> Vec<String> {
    let n = vocab().object_classes.len();
    let mut phrases: Vec<String> = OPENINGS.iter().chain(NOTHING).map(|s| s.to_string()).collect();
    phrases.extend((1..n).map(class_word));
    phrases.extend(SYNONYMS.iter().flat_map(|(_, s)| s.iter().map(|w| w.to_string())));
    phrases.extend(COLOURS.iter().map(|(c, _)| c.to_string()));
    phrases.extend(FINISHES.iter().flat_map(|(_, f)| f.iter().map(|w| w.to_string())));
    phrases.extend(["a an and small large on in the left middle right with", PROMPT, NONE_PHRASE].map(String::from));
    let mut words: Vec<String> = phrases.iter().flat_map(|p| p.split_whitespace().map(str::to_lowercase)).collect();
    words.push(",".into());
    let mut seen = std::collections::HashSet::new();
    words.retain(|w| seen.insert(w.clone()));
    words
}

/// Describe the objects of `inst` inside `rect` (x0, y0, x1, y1 in pixels), largest first, at most `max`.
pub fn describe(frame: &Frame, inst: &InstanceMap, rect: (usize, usize, usize, usize), finishes: &Finishes, whole: bool, max: usize) -> Vec<Seen> {
    let (x0, y0, x1, y1) = rect;
    let mut acc: HashMap<u32, (usize, [f32; 3], usize)> = HashMap::new(); // label -> (pixels, rgb sum, x sum)
    for y in y0..y1 {
        for x in x0..x1 {
            let i = y * inst.width + x;
            let e = acc.entry(inst.labels[i]).or_insert((0, [0.0; 3], 0));
            e.0 += 1;
            for c in 0..3 {
                e.1[c] += frame.rgb[i * 3 + c] as f32;
            }
            e.2 += x;
        }
    }
    let area = ((x1 - x0) * (y1 - y0)) as f32;
    let mut seen: Vec<(usize, Seen)> = acc
        .into_iter()
        .filter(|(_, (n, _, _))| *n >= MIN_PIXELS)
        .filter_map(|(label, (n, rgb, xs))| {
            let class = inst.ids[label as usize].as_deref().and_then(object_id_class).filter(|&c| c != 0)?;
            let mean = rgb.map(|v| v / n as f32);
            let share = n as f32 / area;
            let cx = (xs as f32 / n as f32 - x0 as f32) / (x1 - x0) as f32;
            Some((n, Seen {
                class,
                colour: nearest_colour(mean),
                finish: finishes.of(class),
                size: if share > 0.15 { Some("large") } else if share < 0.02 { Some("small") } else { None },
                place: whole.then_some(if cx < 0.33 { "on the left" } else if cx > 0.67 { "on the right" } else { "in the middle" }),
            }))
        })
        .collect();
    seen.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.class.cmp(&b.1.class)));
    // One phrase per class: the largest instance speaks for the others.
    let mut classes = std::collections::HashSet::new();
    seen.into_iter().map(|(_, s)| s).filter(|s| classes.insert(s.class)).take(max).collect()
}

fn nearest_colour(rgb: [f32; 3]) -> &'static str {
    let d = |c: &[f32; 3]| (0..3).map(|i| (c[i] - rgb[i]).powi(2)).sum::<f32>();
    COLOURS.iter().min_by(|a, b| d(&a.1).total_cmp(&d(&b.1))).map(|(n, _)| *n).expect("colours")
}

/// A fresh caption of a shot's objects: each attribute and synonym is drawn, so phrasings vary.
pub fn caption(objects: &[Seen], rng: &mut Rng) -> String {
    let opening = OPENINGS[rng.below(OPENINGS.len())];
    if objects.is_empty() {
        return format!("{opening} {}", NOTHING[rng.below(NOTHING.len())]);
    }
    let phrases: Vec<String> = objects
        .iter()
        .map(|o| {
            let mut words: Vec<String> = Vec::new();
            if let Some(s) = o.size.filter(|_| rng.uniform() < 0.5) {
                words.push(s.into());
            }
            if rng.uniform() < 0.6 {
                words.push(o.colour.into());
            }
            if let Some(f) = o.finish.filter(|_| rng.uniform() < 0.4) {
                let names = FINISHES[f].1;
                words.push(names[rng.below(names.len())].into());
            }
            let syn = synonyms(o.class);
            let pick = rng.below(syn.len() + 2); // the class word twice as often as each synonym
            words.push(if pick < 2 { class_word(o.class) } else { syn[pick - 2].to_string() });
            if let Some(p) = o.place.filter(|_| rng.uniform() < 0.3) {
                words.push(p.into());
            }
            with_article(&words.join(" "))
        })
        .collect();
    let list = match phrases.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} and {last}", rest.join(" , ")),
        None => unreachable!("objects is not empty"),
    };
    format!("{opening} {list}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_words_split_camel_case() {
        let word = |n: &str| class_word(crate::vocab::object_class_index(n).unwrap());
        assert_eq!(word("ButterKnife"), "butter knife");
        assert_eq!(word("TVStand"), "tv stand");
        assert_eq!(word("CD"), "cd");
        assert_eq!(word("Glassbottle"), "glass bottle");
        assert_eq!(prompts().len(), vocab().object_classes.len());
        assert_eq!(prompts()[0], "a photo of nothing");
        assert_eq!(prompts()[2], "a photo of an apple");
    }

    #[test]
    fn captions_use_only_known_words_and_vary() {
        let words: std::collections::HashSet<String> = caption_words().into_iter().collect();
        let objects = vec![
            Seen { class: 2, colour: "red", finish: Some(8), size: Some("small"), place: Some("on the left") },
            Seen { class: 45, colour: "white", finish: None, size: None, place: None },
        ];
        let mut rng = Rng::new(4);
        let caps: std::collections::HashSet<String> = (0..50).map(|_| caption(&objects, &mut rng)).collect();
        assert!(caps.len() > 20, "{caps:?}");
        for c in caps.iter().chain(&prompts()) {
            for w in c.split_whitespace() {
                assert!(words.contains(w), "{w:?} in {c:?}");
            }
        }
    }
}

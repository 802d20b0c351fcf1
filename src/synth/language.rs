//! English instructions for generated sequences, drawn from paraphrase templates in the style of
//! the Text2HOI and ARCTIC captions ("open the box with both hands", "the left hand holds the
//! capsule machine while the right hand lifts its lid", "pass the mug from the left hand to the
//! right hand").
//!
//! **Style.** Every instruction is plain lower-case text without final punctuation; commas may
//! separate clauses. The object noun always follows "the" or is a possessive ("the box's lid").
//!
//! **Families.** An [`Action`] selects one family of templates:
//!
//! | family              | action                                                            |
//! |---------------------|-------------------------------------------------------------------|
//! | `articulate.one`    | [`Action::Articulate`] with [`ArticulationHands::One`]            |
//! | `articulate.steady` | [`Action::Articulate`] with [`ArticulationHands::ActorAndSteady`] |
//! | `articulate.both`   | [`Action::Articulate`] with [`ArticulationHands::BothOnPart`]     |
//! | `handle.one`        | [`Action::Handle`] with [`HandlingHands::One`]                    |
//! | `handle.both`       | [`Action::Handle`] with [`HandlingHands::Both`]                   |
//! | `handle.pass`       | [`Action::Handle`] with [`HandlingHands::Pass`] (verb "pass")     |
//!
//! Each family has 12 templates, ids `<family>.01` to `<family>.12` ([`template_ids`] lists them
//! all). An id never changes meaning once written: a new phrasing gets a new number. In each
//! family the last two are held out: they use constructions no training template uses (a cleft
//! sentence "it is the right hand that ...", "... alone is enough to ...", "it takes both hands
//! to ...", "each hand takes one side of ..., and together they ..."), so a test on them measures
//! generalisation to new phrasing rather than to a swapped word.
//!
//! **Which templates fit.** A template that does not name the moving part ("open the box") puts
//! the articulation verb on the whole object. That reads right only when the verb says the
//! object's state (one of its words is open, close, closed or shut: opening the lid opens the
//! box) or when the part is the object's namesake (the drawer); "lift the capsule machine" would
//! mean lifting the whole machine, so for "lift", "lower" or "tilt up" only the templates that
//! name the part are eligible.
//!
//! **Verbs.** A verb is a phrase whose first word is the verb ("flip open", "pour from"); only that
//! word is inflected (gerund, third person singular), and a phrase is put before the noun phrase
//! whole ("pull out the drawer"). With a pronoun, a particle goes after it ("pull it out", "pick
//! it up") while a preposition stays with the verb ("pour from it"). After a verb that ends in
//! "with" the hands are named with "in" ("cut with the scissors in the right hand").
//!
//! **Number.** A noun whose last word ends in s but not in ss, us or is counts as plural
//! ("scissors", "blades"; not "glass", "torus"), and takes "them" and "their". A possessive of a
//! noun ending in s uses "of" ("the blades of the scissors"), which reads right either way.

use crate::error::{Error, Result};
use crate::hand::Side;
use crate::object::Wording;

/// Which hands take part in moving an object's articulated part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArticulationHands {
    /// One hand moves the part; the other takes no part (single-hand articulated mode).
    One(Side),
    /// `actor` moves the part while the other hand holds the base steady (bimanual articulated).
    ActorAndSteady { actor: Side },
    /// Both hands hold the moving part and move it together (bimanual articulated).
    BothOnPart,
}

/// Which hands handle a whole (rigid) object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HandlingHands {
    /// One hand (single-hand rigid mode).
    One(Side),
    /// Both hands together (bimanual rigid).
    Both,
    /// `from` picks the object up and hands it to the other hand (bimanual rigid); only with the
    /// verb "pass".
    Pass { from: Side },
}

/// What a sequence shows, as far as its instruction is concerned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action<'a> {
    /// Move the articulated part: `increase` = true for the wording's `increase` verb ("open"),
    /// false for its `decrease` verb ("close").
    Articulate { increase: bool, hands: ArticulationHands },
    /// Handle the whole object with one of its `handling` verbs (`verb` is that string, e.g.
    /// "pour from").
    Handle { verb: &'a str, hands: HandlingHands },
}

/// An instruction drawn from the templates.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Instruction {
    /// The instruction: lower-case, without final punctuation.
    pub text: String,
    /// Stable id of the template that made it, e.g. "articulate.one.03" (see [`template_ids`]).
    pub template: &'static str,
    /// Whether the template is one of the held-out phrasings (never used for training sequences).
    pub held_out: bool,
}

/// The instruction for `action` on the object with `wording`. The template is chosen by `pick`
/// (a uniform number in [0, 1)) among the templates of the action's family that fit it; with
/// `allow_held_out = false` only training templates are eligible. Deterministic: the same
/// arguments give the same instruction.
///
/// Errors ([`Error::InvalidArgument`]) when the action does not fit the wording: `Articulate` on
/// a wording without articulation words; a `Handle` verb that is not in `wording.handling`;
/// `Pass` with a verb other than "pass"; "pass" with hands other than `Pass`; `pick` outside
/// [0, 1) or NaN.
pub fn instruction(
    wording: &Wording,
    action: Action<'_>,
    pick: f32,
    allow_held_out: bool,
) -> Result<Instruction> {
    if !(0.0..1.0).contains(&pick) {
        return Err(Error::invalid("pick", format!("must be a number in [0, 1), got {pick}")));
    }
    let (family, slots) = family_and_slots(wording, action)?;
    let eligible: Vec<&Template> =
        family.iter().filter(|t| (allow_held_out || !t.held_out) && slots.fits(t)).collect();
    // Never empty: every family has training templates that name the part or no part slot at
    // all, and those fit every action of the family (the tests check it).
    let index = ((f64::from(pick) * eligible.len() as f64) as usize).min(eligible.len() - 1);
    let template = eligible[index];
    Ok(Instruction { text: slots.render(template.text), template: template.id, held_out: template.held_out })
}

/// Every template id with whether it is held out, family by family in the order of the module's
/// table, each family numbered from 01.
pub fn template_ids() -> Vec<(&'static str, bool)> {
    FAMILIES.iter().flat_map(|family| family.iter()).map(|t| (t.id, t.held_out)).collect()
}

/// One paraphrase template. `text` holds slots in braces, filled by [`Slots::fill`]:
///
/// - object: `{noun}` "the box", `{it}` "it" / "them";
/// - part: `{part}` "the lid", `{noun_part}` "the box's lid", `{part_of_noun}` "the lid of the
///   box", `{its_part}` "its lid";
/// - verb: `{verb}` "pull out", `{verbs}` "pulls out", `{verbing}` "pulling out", and with a
///   pronoun for the object `{verb_it}` "pull it out", `{verbs_it}` "pulls it out", or for the
///   part `{verb_it_part}`, `{verbs_it_part}`;
/// - hands: `{hand}` "the right hand", `{your_hand}` "your right hand", `{side}` "right" for the
///   hand that acts (moves the part, handles the object, gives it away), and `{other_hand}`,
///   `{your_other_hand}`, `{other}` for the hand that steadies the base or receives the object;
/// - `{with}`: "with" before the hands, or "in" after a verb that ends in "with" ("cut with the
///   scissors in the right hand", not "cut with the scissors with the right hand").
///
/// Every part slot ends in `part}`, which is how [`Slots::fits`] tells whether a template names
/// the part.
struct Template {
    id: &'static str,
    held_out: bool,
    text: &'static str,
}

/// A training template.
const fn train(id: &'static str, text: &'static str) -> Template {
    Template { id, held_out: false, text }
}

/// A held-out template.
const fn held_out(id: &'static str, text: &'static str) -> Template {
    Template { id, held_out: true, text }
}

const ARTICULATE_ONE: &[Template] = &[
    train("articulate.one.01", "{verb} {noun} with {hand}"),
    train("articulate.one.02", "{verb} {noun_part} with {your_hand}"),
    train("articulate.one.03", "{verbing} {noun_part} with {hand}"),
    train("articulate.one.04", "{hand} {verbs} {noun}"),
    train("articulate.one.05", "{hand} {verbs} {part_of_noun}"),
    train("articulate.one.06", "grab {noun_part} with {your_hand} and {verb_it_part}"),
    train("articulate.one.07", "using {hand}, {verb} {part_of_noun}"),
    train("articulate.one.08", "{verb} {noun} with one hand, the {side} one"),
    train("articulate.one.09", "{hand} takes hold of {part_of_noun} and {verbs_it_part}"),
    train("articulate.one.10", "the person {verbs} {noun_part} with their {side} hand"),
    held_out("articulate.one.11", "it is {hand} that {verbs} {noun_part}"),
    held_out("articulate.one.12", "{hand} alone is enough to {verb} {noun}"),
];

const ARTICULATE_STEADY: &[Template] = &[
    train("articulate.steady.01", "{other_hand} holds {noun} while {hand} {verbs} {its_part}"),
    train("articulate.steady.02", "{other_hand} steadies {noun} as {hand} {verbs} {its_part}"),
    train("articulate.steady.03", "hold {noun} steady with {your_other_hand} and {verb_it} with {your_hand}"),
    train("articulate.steady.04", "with {other_hand} on {noun}, {hand} {verbs} {part}"),
    train(
        "articulate.steady.05",
        "{verbing} {part_of_noun} with {hand}, {other_hand} holding the base still",
    ),
    train("articulate.steady.06", "{hand} {verbs} {noun} while {other_hand} keeps {it} in place"),
    train(
        "articulate.steady.07",
        "use {your_other_hand} to brace {noun} and {your_hand} to {verb} {its_part}",
    ),
    train("articulate.steady.08", "{other_hand} holds the base of {noun} and {hand} {verbs} {part}"),
    train(
        "articulate.steady.09",
        "grip {noun} with {your_other_hand}, then {verb} {its_part} with {your_hand}",
    ),
    train(
        "articulate.steady.10",
        "the person steadies {noun} with their {other} hand and {verbs} {its_part} with their {side} hand",
    ),
    held_out(
        "articulate.steady.11",
        "it is {hand} that {verbs} {noun_part}, while {other_hand} only holds the base",
    ),
    held_out(
        "articulate.steady.12",
        "of the two hands on {noun}, {hand} {verbs} {its_part} and {other_hand} merely holds on",
    ),
];

const ARTICULATE_BOTH: &[Template] = &[
    train("articulate.both.01", "{verb} {noun} with both hands"),
    train("articulate.both.02", "{verb} {noun_part} with both hands"),
    train("articulate.both.03", "using both hands, {verb} {part_of_noun}"),
    train("articulate.both.04", "both hands {verb} {noun_part} together"),
    train("articulate.both.05", "{verbing} {noun_part} with both hands"),
    train("articulate.both.06", "grab {noun_part} with both hands and {verb_it_part}"),
    train("articulate.both.07", "{verbing} {noun} two-handed"),
    train("articulate.both.08", "with both hands on {part_of_noun}, {verb_it_part}"),
    train("articulate.both.09", "the left and right hands {verb} {part_of_noun} together"),
    train("articulate.both.10", "the person {verbs} {noun_part} with both hands"),
    held_out("articulate.both.11", "it takes both hands to {verb} {noun_part}"),
    held_out(
        "articulate.both.12",
        "each hand takes one side of {noun_part}, and together they {verb_it_part}",
    ),
];

const HANDLE_ONE: &[Template] = &[
    train("handle.one.01", "{verb} {noun} {with} {hand}"),
    train("handle.one.02", "grab {noun} with {your_hand} and {verb_it}"),
    train("handle.one.03", "using {hand}, {verb} {noun}"),
    train("handle.one.04", "{hand} {verbs} {noun}"),
    train("handle.one.05", "{verbing} {noun} {with} {hand}"),
    train("handle.one.06", "use {your_hand} to {verb} {noun}"),
    train("handle.one.07", "{verb} {noun} one-handed, {with} {hand}"),
    train("handle.one.08", "{hand} reaches for {noun} and {verbs_it}"),
    train("handle.one.09", "the person {verbs} {noun} {with} their {side} hand"),
    train("handle.one.10", "{hand} is {verbing} {noun}"),
    held_out("handle.one.11", "it is {hand} that {verbs} {noun}"),
    held_out("handle.one.12", "{hand} alone is enough to {verb} {noun}"),
];

const HANDLE_BOTH: &[Template] = &[
    train("handle.both.01", "{verb} {noun} {with} both hands"),
    train("handle.both.02", "using both hands, {verb} {noun}"),
    train("handle.both.03", "both hands {verb} {noun}"),
    train("handle.both.04", "{verbing} {noun} {with} both hands"),
    train("handle.both.05", "take {noun} in both hands and {verb_it}"),
    train("handle.both.06", "the left and right hands {verb} {noun} together"),
    train("handle.both.07", "{verb} {noun} two-handed"),
    train("handle.both.08", "with a hand on each side, {verb} {noun}"),
    train("handle.both.09", "the person {verbs} {noun} {with} both hands"),
    train("handle.both.10", "use your two hands to {verb} {noun}"),
    held_out("handle.both.11", "it takes both hands to {verb} {noun}"),
    held_out("handle.both.12", "each hand takes one side of {noun}, and together they {verb_it}"),
];

/// The verb is always "pass", so these templates say it in their own words.
const HANDLE_PASS: &[Template] = &[
    train("handle.pass.01", "pass {noun} from {hand} to {other_hand}"),
    train("handle.pass.02", "hand {noun} over from {hand} to the {other} one"),
    train("handle.pass.03", "{hand} gives {noun} to {other_hand}"),
    train("handle.pass.04", "{hand} passes {noun} to {other_hand}"),
    train("handle.pass.05", "passing {noun} from {hand} to {other_hand}"),
    train("handle.pass.06", "pick up {noun} with {hand} and pass {it} to {other_hand}"),
    train("handle.pass.07", "move {noun} from the {side} hand to the {other} hand"),
    train("handle.pass.08", "transfer {noun} from {hand} into {other_hand}"),
    train("handle.pass.09", "{other_hand} takes {noun} from {hand}"),
    train("handle.pass.10", "with {your_hand}, lift {noun} and hand {it} to your {other} hand"),
    held_out("handle.pass.11", "{hand} lets go of {noun} once {other_hand} has a grip on {it}"),
    held_out(
        "handle.pass.12",
        "the {side} hand starts with {noun} and the {other} hand ends up holding {it}",
    ),
];

/// Every family, in the order [`template_ids`] lists them.
const FAMILIES: [&[Template]; 6] =
    [ARTICULATE_ONE, ARTICULATE_STEADY, ARTICULATE_BOTH, HANDLE_ONE, HANDLE_BOTH, HANDLE_PASS];

/// The family for `action` and the words its slots take, or why the action does not fit `wording`.
fn family_and_slots<'w>(
    wording: &'w Wording,
    action: Action<'w>,
) -> Result<(&'static [Template], Slots<'w>)> {
    let noun = wording.noun.as_str();
    match action {
        Action::Articulate { increase, hands } => {
            let words = wording.articulation.as_ref().ok_or_else(|| {
                Error::invalid(
                    "action",
                    format!(
                        "the {noun} has no articulation words (a rigid object has no part to move); \
                         use Action::Handle with one of its handling verbs"
                    ),
                )
            })?;
            let verb = if increase { &words.increase } else { &words.decrease };
            let (family, hand, other) = match hands {
                ArticulationHands::One(side) => (ARTICULATE_ONE, Some(side), None),
                ArticulationHands::ActorAndSteady { actor } => {
                    (ARTICULATE_STEADY, Some(actor), Some(actor.mirrored()))
                }
                ArticulationHands::BothOnPart => (ARTICULATE_BOTH, None, None),
            };
            Ok((family, Slots { noun, part: Some(&words.part), verb, hand, other }))
        }
        Action::Handle { verb, hands } => {
            if !wording.handling.iter().any(|v| v == verb) {
                let known = if wording.handling.is_empty() {
                    "none".to_string()
                } else {
                    wording.handling.join(", ")
                };
                return Err(Error::invalid(
                    "action",
                    format!("'{verb}' is not a handling verb of the {noun} (its handling verbs: {known})"),
                ));
            }
            let passing = verb == "pass";
            let (family, hand, other) = match hands {
                HandlingHands::Pass { from } if passing => (HANDLE_PASS, Some(from), Some(from.mirrored())),
                HandlingHands::Pass { .. } => {
                    return Err(Error::invalid(
                        "action",
                        format!(
                            "HandlingHands::Pass hands the object from one hand to the other and goes only \
                             with the verb 'pass', not '{verb}'"
                        ),
                    ))
                }
                _ if passing => {
                    return Err(Error::invalid(
                        "action",
                        format!(
                            "the verb 'pass' hands the object from one hand to the other, so it needs \
                             HandlingHands::Pass, not {hands:?}"
                        ),
                    ))
                }
                HandlingHands::One(side) => (HANDLE_ONE, Some(side), None),
                HandlingHands::Both => (HANDLE_BOTH, None, None),
            };
            Ok((family, Slots { noun, part: None, verb, hand, other }))
        }
    }
}

/// The words a template's slots are filled with, for one action on one object.
struct Slots<'w> {
    noun: &'w str,
    /// The moving part, for an articulate action.
    part: Option<&'w str>,
    verb: &'w str,
    /// The hand that acts; `None` when both hands act alike.
    hand: Option<Side>,
    /// The hand that steadies or receives; `None` when it takes no part or acts like `hand`.
    other: Option<Side>,
}

impl Slots<'_> {
    /// Whether `template` reads right for these words (see the module doc, "Which templates fit").
    fn fits(&self, template: &Template) -> bool {
        match self.part {
            Some(part) => {
                template.text.contains("part}") || verb_moves_whole_object(self.noun, part, self.verb)
            }
            None => true,
        }
    }

    /// `text` with its slots filled; a slot these words cannot fill (a part slot in a handling
    /// template, `{other_hand}` in a one-hand template) is left as written.
    fn render(&self, text: &str) -> String {
        let mut out = String::with_capacity(text.len() + 48);
        let mut rest = text;
        while let Some(open) = rest.find('{') {
            out.push_str(&rest[..open]);
            let from_brace = &rest[open..];
            let filled =
                from_brace.find('}').and_then(|close| Some((close, self.fill(&from_brace[1..close])?)));
            match filled {
                Some((close, value)) => {
                    out.push_str(&value);
                    rest = &from_brace[close + 1..];
                }
                None => {
                    out.push('{');
                    rest = &from_brace[1..];
                }
            }
        }
        out.push_str(rest);
        out
    }

    /// The words for the slot `name` (see [`Template`]), or `None` when these words have none.
    fn fill(&self, name: &str) -> Option<String> {
        let noun = self.noun;
        let hand = |side: Option<Side>, owner: &str| side.map(|s| format!("{owner} {} hand", s.name()));
        Some(match name {
            "noun" => format!("the {noun}"),
            "it" => object_pronoun(noun).to_string(),
            "part" => format!("the {}", self.part?),
            "noun_part" => possessive(noun, self.part?),
            "part_of_noun" => part_of(noun, self.part?),
            "its_part" => format!("{} {}", possessive_pronoun(noun), self.part?),
            "verb" => self.verb.to_string(),
            "verbs" => third_person(self.verb),
            "verbing" => gerund(self.verb),
            "verb_it" => with_pronoun(self.verb, object_pronoun(noun)),
            "verbs_it" => with_pronoun(&third_person(self.verb), object_pronoun(noun)),
            "verb_it_part" => with_pronoun(self.verb, object_pronoun(self.part?)),
            "verbs_it_part" => with_pronoun(&third_person(self.verb), object_pronoun(self.part?)),
            "hand" => hand(self.hand, "the")?,
            "your_hand" => hand(self.hand, "your")?,
            "side" => self.hand?.name().to_string(),
            "other_hand" => hand(self.other, "the")?,
            "your_other_hand" => hand(self.other, "your")?,
            "other" => self.other?.name().to_string(),
            "with" => if self.verb.rsplit(' ').next() == Some("with") { "in" } else { "with" }.to_string(),
            _ => return None,
        })
    }
}

/// Whether the articulation verb `verb` can take the whole object as its object: it says the
/// object's state ("open", "flip closed", "snap shut"), or the part is the object's namesake.
fn verb_moves_whole_object(noun: &str, part: &str, verb: &str) -> bool {
    part == noun || verb.split(' ').any(|word| matches!(word, "open" | "close" | "closed" | "shut"))
}

/// Whether `noun` is plural, by its last word (see the module doc, "Number").
fn is_plural(noun: &str) -> bool {
    let last = noun.rsplit(' ').next().unwrap_or(noun);
    last.ends_with('s') && !["ss", "us", "is"].iter().any(|ending| last.ends_with(ending))
}

/// "it" or "them".
fn object_pronoun(noun: &str) -> &'static str {
    if is_plural(noun) {
        "them"
    } else {
        "it"
    }
}

/// "its" or "their".
fn possessive_pronoun(noun: &str) -> &'static str {
    if is_plural(noun) {
        "their"
    } else {
        "its"
    }
}

/// "the box's lid"; "the blades of the scissors" for a noun ending in s; "the drawer" when the
/// part is the object's namesake.
fn possessive(noun: &str, part: &str) -> String {
    if part == noun || noun.ends_with('s') {
        part_of(noun, part)
    } else {
        format!("the {noun}'s {part}")
    }
}

/// "the lid of the box"; "the drawer" when the part is the object's namesake.
fn part_of(noun: &str, part: &str) -> String {
    if part == noun {
        format!("the {part}")
    } else {
        format!("the {part} of the {noun}")
    }
}

/// Words that, second in a verb phrase, are particles: a pronoun object goes before them ("pull it
/// out"), where a preposition ("pour from") keeps it after.
const PARTICLES: &[&str] = &[
    "apart", "away", "back", "closed", "down", "in", "off", "on", "open", "out", "over", "shut", "together",
    "up",
];

/// The verb phrase `phrase` (in any form) with the pronoun `pronoun` as its object.
fn with_pronoun(phrase: &str, pronoun: &str) -> String {
    match phrase.split_once(' ') {
        Some((verb, rest)) if rest.split(' ').next().is_some_and(|word| PARTICLES.contains(&word)) => {
            format!("{verb} {pronoun} {rest}")
        }
        _ => format!("{phrase} {pronoun}"),
    }
}

/// The gerund of a verb phrase: "flip open" → "flipping open", "drink from" → "drinking from".
fn gerund(phrase: &str) -> String {
    inflect_first_word(phrase, gerund_of_verb)
}

/// The third person singular present of a verb phrase: "push in" → "pushes in", "carry" →
/// "carries".
fn third_person(phrase: &str) -> String {
    inflect_first_word(phrase, third_person_of_verb)
}

/// `phrase` with its first word (the verb) inflected by `inflect`.
fn inflect_first_word(phrase: &str, inflect: fn(&str) -> String) -> String {
    match phrase.split_once(' ') {
        Some((verb, rest)) => format!("{} {rest}", inflect(verb)),
        None => inflect(phrase),
    }
}

/// "close" → "closing", "tie" → "tying", "see" → "seeing", "flip" → "flipping", "open" → "opening".
fn gerund_of_verb(verb: &str) -> String {
    if verb == "be" {
        return "being".into();
    }
    if let Some(stem) = verb.strip_suffix("ie") {
        return format!("{stem}ying");
    }
    if let Some(stem) = verb.strip_suffix('e') {
        // The e is silent after a consonant ("close", "squeeze", "argue") and kept in "see",
        // "hoe", "dye".
        return if stem.ends_with(['e', 'o', 'y']) { format!("{verb}ing") } else { format!("{stem}ing") };
    }
    match doubled_final_consonant(verb) {
        Some(last) => format!("{verb}{last}ing"),
        None => format!("{verb}ing"),
    }
}

/// "push" → "pushes", "carry" → "carries", "go" → "goes", "open" → "opens".
fn third_person_of_verb(verb: &str) -> String {
    match verb {
        "be" => return "is".into(),
        "have" => return "has".into(),
        _ => {}
    }
    let letters: Vec<char> = verb.chars().collect();
    let n = letters.len();
    let after_consonant = n >= 2 && !is_vowel(&letters, n - 2);
    if after_consonant && letters[n - 1] == 'y' {
        format!("{}ies", &verb[..verb.len() - 1])
    } else if ["s", "x", "z", "sh", "ch"].iter().any(|ending| verb.ends_with(ending))
        || (after_consonant && letters[n - 1] == 'o')
    {
        format!("{verb}es")
    } else {
        format!("{verb}s")
    }
}

/// Verbs of more than one syllable stressed on the last one, which double their final consonant
/// like a one-syllable verb ("begin" → "beginning"; but "open" → "opening", "visit" → "visiting").
const STRESSED_ON_LAST_SYLLABLE: &[&str] = &[
    "admit", "begin", "commit", "compel", "control", "equip", "forget", "occur", "omit", "patrol", "permit",
    "prefer", "propel", "refer", "regret", "submit", "transfer", "unclip", "unplug", "unwrap", "unzip",
    "upset",
];

/// The consonant a verb doubles before -ing: a verb ending consonant–vowel–consonant (not w, x
/// or y) that is one syllable ("flip", "stir", "quit") or stressed on its last one.
fn doubled_final_consonant(verb: &str) -> Option<char> {
    let letters: Vec<char> = verb.chars().collect();
    let n = letters.len();
    if n < 3 {
        return None;
    }
    let last = letters[n - 1];
    let ends_cvc = !is_vowel(&letters, n - 3)
        && is_vowel(&letters, n - 2)
        && !is_vowel(&letters, n - 1)
        && !matches!(last, 'w' | 'x' | 'y');
    let vowel_groups =
        (0..n).filter(|&i| is_vowel(&letters, i) && (i == 0 || !is_vowel(&letters, i - 1))).count();
    (ends_cvc && (vowel_groups == 1 || STRESSED_ON_LAST_SYLLABLE.contains(&verb))).then_some(last)
}

/// Whether `letters[i]` is sounded as a vowel: a, e, i, o, u (but not the u of "qu"), and y after
/// a consonant ("try").
fn is_vowel(letters: &[char], i: usize) -> bool {
    match letters[i] {
        'a' | 'e' | 'i' | 'o' => true,
        'u' => i == 0 || letters[i - 1] != 'q',
        'y' => i > 0 && !is_vowel(letters, i - 1),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::object::library::library;

    const SIDES: [Side; 2] = [Side::Left, Side::Right];

    fn wordings() -> Vec<Wording> {
        library().unwrap().iter().map(|object| object.info().wording.clone()).collect()
    }

    fn wording(noun: &str) -> Wording {
        wordings().into_iter().find(|w| w.noun == noun).unwrap()
    }

    /// Every action that fits `wording`: both articulation verbs with every hand arrangement for
    /// an articulated object, and every handling verb with the hands it allows.
    fn actions(wording: &Wording) -> Vec<Action<'_>> {
        let mut actions = Vec::new();
        if wording.articulation.is_some() {
            for increase in [true, false] {
                let mut arrangement = vec![ArticulationHands::BothOnPart];
                for side in SIDES {
                    arrangement.push(ArticulationHands::One(side));
                    arrangement.push(ArticulationHands::ActorAndSteady { actor: side });
                }
                actions.extend(arrangement.into_iter().map(|hands| Action::Articulate { increase, hands }));
            }
        }
        for verb in &wording.handling {
            let hands = if verb == "pass" {
                SIDES.map(|from| HandlingHands::Pass { from }).to_vec()
            } else {
                vec![HandlingHands::One(Side::Left), HandlingHands::One(Side::Right), HandlingHands::Both]
            };
            actions.extend(hands.into_iter().map(|hands| Action::Handle { verb, hands }));
        }
        actions
    }

    fn words(text: &str) -> Vec<&str> {
        text.split(|c: char| !c.is_alphanumeric() && c != '-').filter(|w| !w.is_empty()).collect()
    }

    fn has_word(text: &str, word: &str) -> bool {
        words(text).contains(&word)
    }

    /// The ids `instruction` gives for picks spread over [0, 1).
    fn ids_reached(wording: &Wording, action: Action<'_>, allow_held_out: bool) -> BTreeSet<&'static str> {
        (0..1000)
            .map(|k| {
                instruction(wording, action, (k as f32 + 0.5) / 1000.0, allow_held_out).unwrap().template
            })
            .collect()
    }

    fn message(result: Result<Instruction>) -> String {
        result.unwrap_err().to_string()
    }

    #[test]
    fn every_fitting_template_renders_for_every_builtin_action() {
        let mut rendered = 0;
        for wording in wordings() {
            for action in actions(&wording) {
                let (family, slots) = family_and_slots(&wording, action).unwrap();
                let verb = slots.verb.split(' ').next().unwrap();
                for template in family.iter().filter(|t| slots.fits(t)) {
                    let text = slots.render(template.text);
                    let context = format!("{} on the {}: '{text}'", template.id, wording.noun);
                    assert!(!text.contains(['{', '}']), "leftover slot in {context}");
                    assert!(!text.contains("  ") && text.trim() == text, "stray space in {context}");
                    assert!(
                        !text.ends_with(['.', '!', '?']) && text.to_lowercase() == text,
                        "style of {context}"
                    );
                    assert!(text.contains(&wording.noun), "no noun in {context}");
                    match (slots.hand, slots.other) {
                        (Some(hand), None) => {
                            assert!(has_word(&text, hand.name()), "no '{}' in {context}", hand.name());
                            assert!(!has_word(&text, hand.mirrored().name()), "other side in {context}");
                        }
                        (Some(hand), Some(other)) => {
                            assert!(
                                has_word(&text, hand.name()) && has_word(&text, other.name()),
                                "{context}"
                            )
                        }
                        _ => {}
                    }
                    if !template.id.starts_with("handle.pass.") {
                        let form = if template.text.contains("{verbing}") {
                            gerund_of_verb(verb)
                        } else if template.text.contains("{verbs") {
                            third_person_of_verb(verb)
                        } else {
                            verb.to_string()
                        };
                        assert!(has_word(&text, &form), "no '{form}' in {context}");
                    }
                    rendered += 1;
                }
            }
        }
        assert!(rendered > 2000, "only {rendered} renderings");
    }

    #[test]
    fn picks_reach_every_eligible_template_and_respect_held_out() {
        for wording in wordings() {
            for action in actions(&wording) {
                let (family, slots) = family_and_slots(&wording, action).unwrap();
                let fitting: Vec<&Template> = family.iter().filter(|t| slots.fits(t)).collect();
                let all: BTreeSet<_> = fitting.iter().map(|t| t.id).collect();
                let train: BTreeSet<_> = fitting.iter().filter(|t| !t.held_out).map(|t| t.id).collect();
                assert_eq!(ids_reached(&wording, action, true), all, "{action:?} on the {}", wording.noun);
                assert_eq!(ids_reached(&wording, action, false), train, "{action:?} on the {}", wording.noun);
            }
        }
    }

    #[test]
    fn picks_at_the_ends_of_the_range_are_accepted() {
        let mug = wording("mug");
        let action = Action::Handle { verb: "lift", hands: HandlingHands::One(Side::Right) };
        assert_eq!(instruction(&mug, action, 0.0, true).unwrap().template, "handle.one.01");
        let largest_below_one = f32::from_bits(1.0f32.to_bits() - 1);
        assert_eq!(instruction(&mug, action, largest_below_one, true).unwrap().template, "handle.one.12");
        assert_eq!(instruction(&mug, action, largest_below_one, false).unwrap().template, "handle.one.10");
    }

    #[test]
    fn instructions_are_deterministic() {
        let laptop = wording("laptop");
        let action = Action::Articulate {
            increase: true,
            hands: ArticulationHands::ActorAndSteady { actor: Side::Left },
        };
        for pick in [0.0, 0.3, 0.77, 0.999] {
            assert_eq!(
                instruction(&laptop, action, pick, true).unwrap(),
                instruction(&laptop, action, pick, true).unwrap()
            );
        }
    }

    #[test]
    fn template_table_is_well_formed() {
        let ids = template_ids();
        assert_eq!(ids.iter().map(|(id, _)| id).collect::<BTreeSet<_>>().len(), ids.len(), "ids not unique");
        let names = [
            "articulate.one",
            "articulate.steady",
            "articulate.both",
            "handle.one",
            "handle.both",
            "handle.pass",
        ];
        for (family, name) in FAMILIES.iter().zip(names) {
            assert!((8..=14).contains(&family.len()), "{name} has {} templates", family.len());
            let held = family.iter().filter(|t| t.held_out).count();
            assert_eq!(held, 2, "{name} holds out {held}");
            assert!(family.len() - held >= 6, "{name}");
            for (i, template) in family.iter().enumerate() {
                assert_eq!(template.id, format!("{name}.{:02}", i + 1));
                assert_eq!(template.text, template.text.trim());
            }
        }
        assert_eq!(ids.len(), FAMILIES.iter().map(|f| f.len()).sum::<usize>());
    }

    #[test]
    fn renderings_include_the_caption_styles_aimed_at() {
        let mut texts = BTreeSet::new();
        for wording in wordings() {
            for action in actions(&wording) {
                let (family, slots) = family_and_slots(&wording, action).unwrap();
                texts.extend(family.iter().filter(|t| slots.fits(t)).map(|t| slots.render(t.text)));
            }
        }
        for expected in [
            "open the box with both hands",
            "the left hand holds the capsule machine while the right hand lifts its lid",
            "the left hand steadies the microwave as the right hand opens its door",
            "lifting the mug with the right hand",
            "grab the laptop's lid with your right hand and open it",
            "open the laptop with the right hand",
            "the right hand opens the laptop",
            "pass the mug from the left hand to the right hand",
            "hand the mug over from the right hand to the left one",
            "the left hand gives the mug to the right hand",
            "lift the box with both hands",
            "using both hands, lift the bowl",
            "pour from the mug with the right hand",
            "the right hand pours from the mug",
            "grab the drawer with your left hand and pull it out",
            "the right hand takes hold of the head of the mixer and tilts it up",
            "the left hand holds the scissors while the right hand opens their blades",
            "grab the phone with your right hand and pick it up",
            "the right hand reaches for the hammer and hammers with it",
            "pick up the scissors with the left hand and pass them to the right hand",
            "cut with the scissors in the right hand",
            "hammering with the hammer in both hands",
            "the person toasts with the wine glass in their left hand",
        ] {
            assert!(texts.contains(expected), "'{expected}' is not among the renderings");
        }
    }

    #[test]
    fn part_less_templates_are_skipped_for_verbs_that_would_move_the_whole_object() {
        let capsule = wording("capsule machine");
        let mixer = wording("mixer");
        for (wording, increase) in [(&capsule, true), (&mixer, true), (&mixer, false)] {
            for hands in [ArticulationHands::One(Side::Right), ArticulationHands::BothOnPart] {
                for k in 0..100 {
                    let pick = k as f32 / 100.0;
                    let text = instruction(wording, Action::Articulate { increase, hands }, pick, true)
                        .unwrap()
                        .text;
                    let part = &wording.articulation.as_ref().unwrap().part;
                    assert!(has_word(&text, part), "'{text}' does not name the {part}");
                }
            }
        }
        let both = Action::Articulate { increase: false, hands: ArticulationHands::BothOnPart };
        assert!(
            ids_reached(&capsule, both, true).contains("articulate.both.01"),
            "'close' reads on the object"
        );
    }

    #[test]
    fn mismatched_actions_are_refused_with_the_reason() {
        let mug = wording("mug");
        let one = HandlingHands::One(Side::Right);
        let articulate = Action::Articulate { increase: true, hands: ArticulationHands::BothOnPart };
        let text = message(instruction(&mug, articulate, 0.5, true));
        assert!(text.contains("mug") && text.contains("no articulation words"), "{text}");

        let text = message(instruction(&mug, Action::Handle { verb: "fly", hands: one }, 0.5, true));
        assert!(
            text.contains("'fly' is not a handling verb") && text.contains("drink from, pour from"),
            "{text}"
        );

        let pass_lift = Action::Handle { verb: "lift", hands: HandlingHands::Pass { from: Side::Left } };
        let text = message(instruction(&mug, pass_lift, 0.5, true));
        assert!(text.contains("only with the verb 'pass', not 'lift'"), "{text}");

        for hands in [one, HandlingHands::Both] {
            let text = message(instruction(&mug, Action::Handle { verb: "pass", hands }, 0.5, true));
            assert!(
                text.contains("needs HandlingHands::Pass") && text.contains(&format!("{hands:?}")),
                "{text}"
            );
        }

        for pick in [1.0, -0.1, 1.5, f32::NAN, f32::INFINITY] {
            let text = message(instruction(&mug, Action::Handle { verb: "lift", hands: one }, pick, true));
            assert!(text.starts_with("pick: must be a number in [0, 1)"), "{text}");
        }
    }

    #[test]
    fn verbs_inflect() {
        // (verb phrase, gerund, third person): every verb the library uses, then common others.
        let table = [
            ("open", "opening", "opens"),
            ("close", "closing", "closes"),
            ("flip open", "flipping open", "flips open"),
            ("flip closed", "flipping closed", "flips closed"),
            ("snap shut", "snapping shut", "snaps shut"),
            ("tilt up", "tilting up", "tilts up"),
            ("lower", "lowering", "lowers"),
            ("lift", "lifting", "lifts"),
            ("pull out", "pulling out", "pulls out"),
            ("push in", "pushing in", "pushes in"),
            ("carry", "carrying", "carries"),
            ("pass", "passing", "passes"),
            ("shake", "shaking", "shakes"),
            ("move", "moving", "moves"),
            ("push", "pushing", "pushes"),
            ("pull", "pulling", "pulls"),
            ("flip", "flipping", "flips"),
            ("hold", "holding", "holds"),
            ("pick up", "picking up", "picks up"),
            ("call with", "calling with", "calls with"),
            ("squeeze", "squeezing", "squeezes"),
            ("pour", "pouring", "pours"),
            ("cut with", "cutting with", "cuts with"),
            ("drink from", "drinking from", "drinks from"),
            ("pour from", "pouring from", "pours from"),
            ("inspect", "inspecting", "inspects"),
            ("turn", "turning", "turns"),
            ("roll", "rolling", "rolls"),
            ("hammer with", "hammering with", "hammers with"),
            ("toast with", "toasting with", "toasts with"),
            ("switch on", "switching on", "switches on"),
            ("point", "pointing", "points"),
            ("grab", "grabbing", "grabs"),
            ("rotate", "rotating", "rotates"),
            ("put", "putting", "puts"),
            ("place", "placing", "places"),
            ("stir", "stirring", "stirs"),
            ("cut", "cutting", "cuts"),
            ("tip", "tipping", "tips"),
            ("shut", "shutting", "shuts"),
            ("quit", "quitting", "quits"),
            ("begin", "beginning", "begins"),
            ("visit", "visiting", "visits"),
            ("offer", "offering", "offers"),
            ("fix", "fixing", "fixes"),
            ("tow", "towing", "tows"),
            ("play", "playing", "plays"),
            ("try", "trying", "tries"),
            ("tie", "tying", "ties"),
            ("see", "seeing", "sees"),
            ("argue", "arguing", "argues"),
            ("reach", "reaching", "reaches"),
            ("slide", "sliding", "slides"),
            ("buzz", "buzzing", "buzzes"),
            ("go", "going", "goes"),
            ("have", "having", "has"),
        ];
        for (verb, ing, third) in table {
            assert_eq!(gerund(verb), ing, "gerund of '{verb}'");
            assert_eq!(third_person(verb), third, "third person of '{verb}'");
        }
        let library_verbs: BTreeSet<String> = wordings()
            .iter()
            .flat_map(|w| {
                let articulation =
                    w.articulation.iter().flat_map(|a| [a.increase.clone(), a.decrease.clone()]);
                w.handling.iter().cloned().chain(articulation).collect::<Vec<_>>()
            })
            .collect();
        for verb in &library_verbs {
            assert!(table.iter().any(|(v, _, _)| v == verb), "library verb '{verb}' is not in the table");
        }
    }

    #[test]
    fn pronouns_and_possessives_follow_the_noun() {
        assert_eq!(with_pronoun("pull out", "it"), "pull it out");
        assert_eq!(with_pronoun("snaps shut", "it"), "snaps it shut");
        assert_eq!(with_pronoun("pour from", "it"), "pour from it");
        assert_eq!(with_pronoun("open", "them"), "open them");
        assert_eq!(possessive("box", "lid"), "the box's lid");
        assert_eq!(possessive("waffle iron", "top plate"), "the waffle iron's top plate");
        assert_eq!(possessive("scissors", "blades"), "the blades of the scissors");
        assert_eq!(possessive("drawer", "drawer"), "the drawer");
        assert_eq!(part_of("laptop", "lid"), "the lid of the laptop");
        for plural in ["scissors", "blades", "salad tongs"] {
            assert!(is_plural(plural), "{plural}");
        }
        for singular in ["box", "wine glass", "torus", "lid", "top plate", "axis"] {
            assert!(!is_plural(singular), "{singular}");
        }
    }
}

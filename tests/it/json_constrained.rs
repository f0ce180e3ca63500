//! Schema-constrained JSON decoding on the real models (SmolLM2 135M, Gemma 3 270M): every
//! output parses and validates (checked with the independent `jsonschema` validator), ids come
//! only from their enum, the mask does not change outputs the model would produce anyway, and
//! schemas the grammar cannot enforce are refused by name. Also the token-trie construction.

use retask::engine::json::vocab::{trie_token_bytes, EngineTokEnv};
use retask::engine::json::{self, JsonGenerationError};
use retask::engine::{
    GenerateOptions, GenerateRequest, Llm, Message, Prompt, SamplingOptions, StopReason,
    TextGenerator,
};
use serde_json::{json, Value};
use std::sync::MutexGuard;
use toktrie::{TokTrie, TokenizerEnv};

const MODELS: [&str; 2] = [
    crate::support::models::SMOLLM2,
    crate::support::models::GEMMA3,
];
const SEEDS: u64 = 20;

fn model(id: &str) -> MutexGuard<'static, Llm> {
    crate::support::models::llm(id)
}

fn ids() -> Vec<String> {
    let kinds = [
        "cup", "plate", "bowl", "knife", "fork", "spoon", "pan", "pot", "kettle", "towel",
        "sponge", "bottle", "jar", "lid", "board", "apple", "bread", "egg", "milk", "sink",
        "fridge", "oven", "stove", "table", "chair", "drawer", "shelf", "basket", "mug", "glass",
        "tray", "box", "bag", "soap", "brush", "bin", "lamp", "book", "phone", "key", "remote",
        "pillow",
    ];
    kinds
        .iter()
        .enumerate()
        .map(|(i, k)| format!("{k}_{}", i % 7 + 1))
        .collect()
}

/// (name, user prompt, schema). Strings are bounded by pattern so that every document fits in
/// the token budget whatever the sampler picks.
fn schemas() -> Vec<(&'static str, &'static str, Value)> {
    let word = json!({"type": "string", "pattern": "^[a-z][a-z ]{0,9}$"});
    vec![
        (
            "flat object",
            "Describe a person as JSON with a name, an age and whether they are vegan.",
            json!({
                "type": "object",
                "properties": {
                    "name": word,
                    "age": {"type": "integer", "minimum": 0, "maximum": 120},
                    "vegan": {"type": "boolean"}
                },
                "required": ["name", "age", "vegan"],
                "additionalProperties": false
            }),
        ),
        (
            "enum field",
            "Which verb and which hand? Answer as JSON for: pick up the cup with the left hand.",
            json!({
                "type": "object",
                "properties": {
                    "verb": {"enum": ["pick", "place", "open", "close", "wash", "cut", "pour"]},
                    "hand": {"type": "string", "enum": ["left", "right", "both"]}
                },
                "required": ["verb", "hand"]
            }),
        ),
        (
            "nested object",
            "Give the action and where it happens, as JSON: wash the mug in the kitchen sink.",
            json!({
                "type": "object",
                "properties": {
                    "action": {
                        "type": "object",
                        "properties": {"verb": word, "noun": word},
                        "required": ["verb", "noun"],
                        "additionalProperties": false
                    },
                    "place": {
                        "type": "object",
                        "properties": {
                            "room": {"enum": ["kitchen", "bathroom", "bedroom", "garage"]},
                            "height_cm": {"type": "integer", "minimum": 0, "maximum": 300}
                        },
                        "required": ["room", "height_cm"],
                        "additionalProperties": false
                    }
                },
                "required": ["action", "place"],
                "additionalProperties": false
            }),
        ),
        (
            "array of objects",
            "List the steps to make tea as JSON.",
            json!({
                "type": "object",
                "properties": {
                    "steps": {
                        "type": "array",
                        "minItems": 2,
                        "maxItems": 3,
                        "items": {
                            "type": "object",
                            "properties": {
                                "verb": {"enum": ["take", "fill", "boil", "pour", "wait"]},
                                "object": word
                            },
                            "required": ["verb", "object"],
                            "additionalProperties": false
                        }
                    }
                },
                "required": ["steps"],
                "additionalProperties": false
            }),
        ),
        (
            "anyOf",
            "Can a cup hold 300 ml? Answer as JSON with either a number or an error.",
            json!({
                "anyOf": [
                    {
                        "type": "object",
                        "properties": {"ml": {"type": "integer", "minimum": 0, "maximum": 5000}},
                        "required": ["ml"],
                        "additionalProperties": false
                    },
                    {
                        "type": "object",
                        "properties": {"error": word, "retry": {"type": "boolean"}},
                        "required": ["error"],
                        "additionalProperties": false
                    },
                    {"type": "null"}
                ]
            }),
        ),
        (
            "enum of 42 ids",
            "Which object should be moved, and onto which? Answer as JSON with their ids.",
            json!({
                "type": "object",
                "properties": {
                    "object": {"type": "string", "enum": ids()},
                    "onto": {"type": "array", "items": {"enum": ids()}, "minItems": 1, "maxItems": 2}
                },
                "required": ["object", "onto"],
                "additionalProperties": false
            }),
        ),
    ]
}

fn chat(user: &str) -> Vec<Message> {
    vec![
        Message::system("You reply with a single JSON object and nothing else.".to_string()),
        Message::user(user.to_string()),
    ]
}

fn options(schema: Option<&Value>, seed: u64, sampling: SamplingOptions) -> GenerateOptions {
    GenerateOptions {
        max_tokens: 96,
        sampling: SamplingOptions { seed, ..sampling },
        json_schema: schema.cloned(),
        ..GenerateOptions::default()
    }
}

fn temperature_one() -> SamplingOptions {
    SamplingOptions {
        temperature: 1.0,
        top_k: 0,
        top_p: 1.0,
        repetition_penalty: 1.0,
        ..SamplingOptions::default()
    }
}

#[test]
fn every_output_parses_and_validates_for_both_models() {
    for id in MODELS {
        let mut llm = model(id);
        for (name, prompt, schema) in schemas() {
            let validator = jsonschema::validator_for(&schema).expect("test schema is valid");
            let requests: Vec<GenerateRequest> = (0..SEEDS)
                .map(|seed| {
                    GenerateRequest::chat(
                        chat(prompt),
                        options(Some(&schema), seed, temperature_one()),
                    )
                })
                .collect();
            let generations = llm.generate_batch(&requests).expect("generation runs");
            let mut mask_us: Vec<f32> = Vec::new();
            for (seed, generation) in generations.iter().enumerate() {
                let document = json::parse_json_generation(generation)
                    .unwrap_or_else(|e| panic!("{id} / {name} / seed {seed}: {e}"));
                if let Err(e) = validator.validate(&document) {
                    panic!("{id} / {name} / seed {seed}: {document} does not validate: {e}");
                }
                mask_us.extend(&generation.stats.constraint_us_per_token);
            }
            let mean = mask_us.iter().sum::<f32>() / mask_us.len().max(1) as f32;
            eprintln!(
                "{id} / {name}: {} valid documents, e.g. {} (constraint {mean:.0} us/token)",
                generations.len(),
                generations[0].text
            );
        }
    }
}

#[test]
fn ids_come_only_from_their_enum() {
    let allowed = ids();
    let schema = json!({
        "type": "object",
        "properties": {
            "objects": {"type": "array", "items": {"type": "string", "enum": allowed}, "minItems": 1, "maxItems": 4}
        },
        "required": ["objects"],
        "additionalProperties": false
    });
    let prompt = "Name up to four objects you would need to bake a cake, as JSON.";
    for id in MODELS {
        let mut llm = model(id);
        let requests: Vec<GenerateRequest> = (0..SEEDS)
            .map(|seed| {
                GenerateRequest::chat(
                    chat(prompt),
                    options(Some(&schema), seed, temperature_one()),
                )
            })
            .collect();
        for (seed, generation) in llm.generate_batch(&requests).unwrap().iter().enumerate() {
            let document = json::parse_json_generation(generation)
                .unwrap_or_else(|e| panic!("{id} / seed {seed}: {e}"));
            let named = document["objects"].as_array().expect("an array of ids");
            assert!(
                (1..=4).contains(&named.len()),
                "{id} / seed {seed}: {document}"
            );
            for object in named {
                let object = object.as_str().expect("ids are strings");
                assert!(
                    allowed.iter().any(|a| a == object),
                    "{id} / seed {seed}: `{object}` is not an id"
                );
            }
        }
    }
}

/// Greedy decoding under a grammar computes only the logits of the tokens the grammar allows
/// where they are few: the tokens must be those of full rows, for every schema, in one batch
/// that mixes such rows with full ones (the sampled requests always get full rows).
#[test]
fn sparse_logits_change_no_token() {
    let greedy = SamplingOptions {
        repetition_penalty: 1.2,
        ..SamplingOptions::greedy()
    };
    let mut requests = Vec::new();
    for (_, prompt, schema) in schemas() {
        requests.push(GenerateRequest::chat(
            chat(prompt),
            options(Some(&schema), 0, greedy.clone()),
        ));
        requests.push(GenerateRequest::chat(
            chat(prompt),
            options(Some(&schema), 1, temperature_one()),
        ));
    }
    for id in MODELS {
        let mut llm = model(id);
        let mut runs = Vec::new();
        for sparse in [false, true] {
            llm.set_sparse_logits(sparse);
            llm.clear_prefix_cache();
            let result = llm.generate_batch(&requests);
            llm.set_sparse_logits(true);
            runs.push(result.expect("generation runs"));
        }
        let (full, sparse) = (&runs[0], &runs[1]);
        let mut sparse_tokens = 0;
        for (i, (f, s)) in full.iter().zip(sparse).enumerate() {
            assert_eq!(
                f.tokens, s.tokens,
                "{id}, request {i}: {} vs {}",
                f.text, s.text
            );
            assert_eq!(f.stats.sparse_logit_tokens, 0, "{id}, request {i}");
            if i % 2 == 1 {
                assert_eq!(s.stats.sparse_logit_tokens, 0, "{id}, sampled request {i}");
            }
            sparse_tokens += s.stats.sparse_logit_tokens;
        }
        let sampled: usize = sparse
            .iter()
            .map(|g| g.stats.generated_tokens - g.stats.forced_tokens)
            .sum();
        eprintln!("{id}: {sparse_tokens} of {sampled} sampled tokens from sparse logits");
        assert!(sparse_tokens > 0, "{id}: no step used sparse logits");
    }
}

/// Where the unconstrained model already writes a valid document (in the layout the grammar
/// fixes: one line, `": "` and `", "`), the constrained run must write the same text.
///
/// The prompts are few-shot completions, since Gemma 3 270M is a base model that does not
/// follow chat instructions. Decoding is greedy: with sampling, the forced-token fast-forward
/// appends grammar-forced tokens without drawing from the random generator while the
/// unconstrained run draws once per token, so the two runs would consume different random
/// numbers from the first forced token on even though the mask allowed every choice.
#[test]
fn the_mask_does_not_change_valid_outputs() {
    let shots = |task: &str, examples: &[(&str, &str)]| {
        let mut prompt = String::new();
        for (input, output) in examples {
            prompt.push_str(&format!("{input}\n{output}\n"));
        }
        prompt.push_str(task);
        prompt.push('\n');
        prompt
    };
    let cases = [
        (
            shots(
                "wash the plate",
                &[
                    ("pick up the cup", r#"{"verb": "pick", "noun": "cup"}"#),
                    ("open the door", r#"{"verb": "open", "noun": "door"}"#),
                ],
            ),
            json!({"type": "object", "properties": {"verb": {"type": "string"}, "noun": {"type": "string"}},
                   "required": ["verb", "noun"]}),
        ),
        (
            shots(
                "Anna is 31",
                &[
                    ("Tom is 25", r#"{"name": "Tom", "age": 25}"#),
                    ("Mia is 40", r#"{"name": "Mia", "age": 40}"#),
                ],
            ),
            json!({"type": "object", "properties": {"name": {"type": "string"}, "age": {"type": "integer"}},
                   "required": ["name", "age"]}),
        ),
        (
            shots(
                "a bathroom with a towel and a sink",
                &[
                    (
                        "a kitchen with a cup and a plate",
                        r#"{"room": "kitchen", "objects": ["cup", "plate"]}"#,
                    ),
                    (
                        "a bedroom with a bed and a lamp",
                        r#"{"room": "bedroom", "objects": ["bed", "lamp"]}"#,
                    ),
                ],
            ),
            json!({"type": "object", "properties": {"room": {"type": "string"}, "objects": {"type": "array", "items": {"type": "string"}}},
                   "required": ["room", "objects"]}),
        ),
        (
            shots(
                "the window is closed",
                &[
                    ("the door is open", r#"{"open": true}"#),
                    ("the box is shut", r#"{"open": false}"#),
                ],
            ),
            json!({"type": "object", "properties": {"open": {"type": "boolean"}}, "required": ["open"]}),
        ),
    ];
    for id in MODELS {
        let mut llm = model(id);
        let mut compared = 0;
        for (prompt, schema) in &cases {
            let validator = jsonschema::validator_for(schema).unwrap();
            let raw = |schema: Option<&Value>| GenerateRequest {
                prompt: Prompt::Raw(prompt.clone()),
                options: GenerateOptions {
                    // The unconstrained side would go on to the next example line.
                    stop_strings: if schema.is_none() {
                        vec!["\n".into()]
                    } else {
                        vec![]
                    },
                    ..options(schema, 0, SamplingOptions::greedy())
                },
            };
            let free = llm.generate(&raw(None)).unwrap();
            let natural = serde_json::from_str::<Value>(&free.text)
                .ok()
                .filter(|doc| validator.is_valid(doc) && spaced_layout(doc) == free.text);
            if natural.is_none() {
                eprintln!(
                    "{id}: skipped, the model's own line is not a valid document: {:?}",
                    free.text
                );
                continue;
            }
            let constrained = llm.generate(&raw(Some(schema))).unwrap();
            assert_eq!(constrained.text, free.text, "{id}: {prompt}");
            assert_eq!(
                constrained.stats.stop_reason,
                StopReason::ConstraintComplete
            );
            eprintln!(
                "{id}: same document with and without the mask ({} of {} tokens forced): {}",
                constrained.stats.forced_tokens, constrained.stats.generated_tokens, free.text
            );
            compared += 1;
        }
        assert!(
            compared >= 3,
            "{id}: fewer than three prompts made the model write a valid document"
        );
    }
}

/// The document as the `Spaced` layout writes it (serde_json keeps property order).
fn spaced_layout(doc: &Value) -> String {
    match doc {
        Value::Object(map) => {
            let fields: Vec<String> = map
                .iter()
                .map(|(k, v)| format!("{}: {}", Value::String(k.clone()), spaced_layout(v)))
                .collect();
            format!("{{{}}}", fields.join(", "))
        }
        Value::Array(items) => {
            format!(
                "[{}]",
                items
                    .iter()
                    .map(spaced_layout)
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
        other => other.to_string(),
    }
}

#[test]
fn unsupported_keywords_are_refused_by_name() {
    let mut llm = model(MODELS[0]);
    let schema = json!({
        "type": "object",
        "properties": {"steps": {"type": "array", "items": {"type": "string"}, "uniqueItems": true}}
    });
    let err = json::generate_json_value(
        &mut *llm,
        &chat("List steps."),
        &schema,
        options(None, 0, SamplingOptions::greedy()),
    )
    .unwrap_err();
    let message = err.to_string();
    assert!(
        message.contains("`uniqueItems`") && message.contains("/properties/steps"),
        "{message}"
    );

    // An unknown string format is refused by the grammar compiler itself, also by name.
    let schema = json!({"type": "string", "format": "phone-number"});
    let err = json::compile_json_schema(
        &schema,
        llm.tokenizer(),
        llm.stop_tokens(),
        llm.info().vocab_size,
    )
    .err()
    .expect("unknown format is an error");
    assert!(err.to_string().contains("phone-number"), "{err}");
}

#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
struct VerbNoun {
    verb: Verb,
    /// At most 10 lowercase letters.
    #[schemars(regex(pattern = r"^[a-z]{1,10}$"))]
    noun: String,
    count: u8,
}

#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
enum Verb {
    Pick,
    Place,
    Open,
}

/// Exercises what `schemars` writes for richer Rust types: `$defs` + `$ref`, `Option` (a
/// type list with null), an enum with data (`oneOf` of tagged objects), a bounded `Vec`.
#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
struct Judgement {
    step: VerbNoun,
    #[schemars(regex(pattern = r"^(left|right)$"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    hand: Option<String>,
    verdict: Verdict,
    #[schemars(length(max = 2))]
    tags: Vec<Verb>,
}

#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
enum Verdict {
    Feasible {
        confidence: u8,
    },
    Infeasible {
        #[schemars(regex(pattern = r"^[a-z ]{1,16}$"))]
        reason: String,
    },
}

/// `generate_json::<T>` against the document the same request yields untyped: the typed value
/// must be exactly that document mapped onto `T`, and the schema's rules (patterns, bounds)
/// must hold on the Rust side too.
fn typed_matches_untyped<T>(llm: &mut Llm, messages: &[Message], options: GenerateOptions) -> T
where
    T: serde::de::DeserializeOwned
        + serde::Serialize
        + schemars::JsonSchema
        + PartialEq
        + std::fmt::Debug,
{
    // Both calls start cold: a reused prefix is computed by other kernels (one row at a time
    // instead of a prompt batch), whose last-bit differences can flip a sample at T = 1.
    llm.clear_prefix_cache();
    let typed: T = json::generate_json(llm, messages, options.clone())
        .unwrap_or_else(|e| panic!("typed generation failed: {e}"));
    llm.clear_prefix_cache();
    let document = json::generate_json_value(llm, messages, &json::schema_of::<T>(), options)
        .unwrap_or_else(|e| panic!("untyped generation failed: {e}"));
    assert_eq!(serde_json::to_value(&typed).unwrap(), document);
    assert_eq!(serde_json::from_value::<T>(document).unwrap(), typed);
    typed
}

fn check_verb_noun(value: &VerbNoun) {
    assert!(
        (1..=10).contains(&value.noun.len()) && value.noun.bytes().all(|b| b.is_ascii_lowercase()),
        "noun breaks ^[a-z]{{1,10}}$: {value:?}"
    );
}

#[test]
fn typed_generation_returns_the_rust_value() {
    for id in MODELS {
        let mut llm = model(id);
        for seed in 0..3 {
            let value: VerbNoun = typed_matches_untyped(
                &mut llm,
                &chat("Give the verb, the noun and how many, as JSON: pick up two cups."),
                options(None, seed, temperature_one()),
            );
            check_verb_noun(&value);
        }
        for seed in 0..2 {
            let value: Judgement = typed_matches_untyped(
                &mut llm,
                &chat("Judge the step 'open the fridge' as JSON: is it feasible in a kitchen?"),
                GenerateOptions {
                    max_tokens: 128,
                    ..options(None, seed, temperature_one())
                },
            );
            check_verb_noun(&value.step);
            assert!(value.tags.len() <= 2, "{value:?}");
            assert!(
                matches!(value.hand.as_deref(), None | Some("left") | Some("right")),
                "{value:?}"
            );
            if let Verdict::Infeasible { reason } = &value.verdict {
                assert!(
                    (1..=16).contains(&reason.len())
                        && reason.bytes().all(|b| b.is_ascii_lowercase() || b == b' '),
                    "{value:?}"
                );
            }
        }
    }
}

#[test]
fn the_compact_layout_writes_no_whitespace() {
    let mut llm = model(MODELS[0]);
    let mut schema = schemas().remove(2).2; // the nested object
    json::JsonLayout::Compact.apply_to(&mut schema);
    for seed in 0..2 {
        let generation = llm
            .generate(&GenerateRequest::chat(
                chat("Give the action and where, as JSON: wash the mug."),
                options(Some(&schema), seed, temperature_one()),
            ))
            .unwrap();
        let document = json::parse_json_generation(&generation).unwrap();
        assert_eq!(generation.text, serde_json::to_string(&document).unwrap());
    }
}

#[test]
fn a_document_cut_off_by_max_tokens_is_an_error_not_a_value() {
    let mut llm = model(MODELS[0]);
    let schema = json!({"type": "object", "properties": {"story": {"type": "string", "minLength": 200}}, "required": ["story"]});
    let err = json::generate_json_value(
        &mut *llm,
        &chat("Tell a story as JSON."),
        &schema,
        GenerateOptions {
            max_tokens: 8,
            ..options(None, 0, SamplingOptions::greedy())
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            JsonGenerationError::Incomplete {
                stop_reason: StopReason::MaxTokens,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn the_trie_holds_text_tokens_by_bytes_and_markers_as_special() {
    for id in MODELS {
        let llm = model(id);
        let tokenizer = llm.tokenizer();
        let vocab = llm.info().vocab_size;
        let env = EngineTokEnv::new(tokenizer, llm.stop_tokens(), vocab).unwrap();
        let trie = env.tok_trie();
        assert_eq!(trie.vocab_size(), vocab);
        assert!(
            env.tokenize_is_canonical(),
            "{id}: the encoder must be canonical to force tokens"
        );
        for t in 0..tokenizer.vocab_size() as u32 {
            let text = tokenizer.token_bytes(t);
            if text.is_empty() {
                assert!(
                    trie.is_special_token(t),
                    "{id}: control token {t} must be special"
                );
                let name = tokenizer.piece(t).unwrap_or("");
                assert_eq!(&trie.token(t)[1..], name.as_bytes(), "{id}: token {t}");
            } else {
                assert_eq!(trie.token(t), text, "{id}: token {t} bytes");
                assert_eq!(trie_token_bytes(tokenizer, t), text);
            }
        }
        // The model's stop tokens are the grammar's end tokens, and markers, not text.
        assert_eq!(trie.eos_tokens(), llm.stop_tokens(), "{id}");
        for &stop in llm.stop_tokens() {
            assert!(trie.is_special_token(stop), "{id}: stop token {stop}");
        }
        let end_marker = if id.starts_with("gemma") {
            "<end_of_turn>"
        } else {
            "<|im_end|>"
        };
        let end = tokenizer.token_id(end_marker).expect("end-of-turn marker");
        assert!(
            llm.stop_tokens().contains(&end),
            "{id}: {end_marker} ends output"
        );
        // Ids past the tokenizer's vocabulary are placeholders that nothing can produce.
        for t in tokenizer.vocab_size() as u32..vocab as u32 {
            assert!(trie.is_special_token(t));
        }

        // Tokenizing forced bytes gives back exactly those bytes, including text that spells
        // a marker (it must not turn into the marker) and bytes that end inside a character.
        let samples: [&[u8]; 5] = [
            b"{\"verb\": \"pick\", \"noun\": \"cup\"}",
            b"  \n\ttabs and\nnewlines",
            "caf\u{e9} \u{1F600} 42".as_bytes(),
            b"<|im_end|><end_of_turn>",
            b"ab\xE2\x82",
        ];
        for s in samples {
            let tokens = env.tokenize_bytes(s);
            assert_eq!(
                trie.decode(&tokens),
                s,
                "{id}: {:?}",
                String::from_utf8_lossy(s)
            );
            assert!(
                tokens.iter().all(|&t| !trie.is_special_token(t)),
                "{id}: {tokens:?}"
            );
        }
        // A whole prompt-like string encodes as the engine's tokenizer encodes it.
        let text = "{\"name\": \"Anna\", \"age\": 31}";
        assert_eq!(
            env.tokenize_bytes(text.as_bytes()),
            tokenizer.encode(text).unwrap()
        );
        assert_eq!(TokTrie::SPECIAL_TOKEN_MARKER, 0xFF);
    }
}

#[test]
fn run_time_narrowing_restricts_the_output() {
    let mut schema = json::schema_of::<VerbNoun>();
    json::restrict_enum(&mut schema, "/properties/noun", ["mug", "kettle"]).unwrap();
    json::set_const(&mut schema, "/properties/count", 2).unwrap();
    for id in MODELS {
        let mut llm = model(id);
        for seed in 0..3 {
            let document = json::generate_json_value(
                &mut *llm,
                &chat("Give the verb, the noun and how many, as JSON: open two cups."),
                &schema,
                options(None, seed, temperature_one()),
            )
            .unwrap();
            assert!(
                ["mug", "kettle"].contains(&document["noun"].as_str().unwrap()),
                "{document}"
            );
            assert_eq!(document["count"], 2, "{document}");
        }
    }
}

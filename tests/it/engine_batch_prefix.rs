//! Prefix reuse inside one batch: several requests of a `generate_batch` call that share a
//! cached prefix each start from it (the engine copies the cache for all but one), and the
//! outputs are those of fresh runs. Interleaved conversations keep their prefixes alive when
//! the caller reserves room for them.

use crate::support::models::{llm, SMOLLM2};
use retask::engine::{GenerateOptions, GenerateRequest, Message, SamplingOptions, TextGenerator};

fn ask(context: &str, question: &str) -> GenerateRequest {
    GenerateRequest::chat(
        vec![
            Message::system("You answer in a few words."),
            Message::user(format!("{context}\n\n{question}")),
        ],
        GenerateOptions {
            max_tokens: 8,
            sampling: SamplingOptions::greedy(),
            ..GenerateOptions::default()
        },
    )
}

#[test]
fn requests_of_one_batch_share_a_cached_prefix() {
    let mut model = llm(SMOLLM2);
    model.clear_prefix_cache();
    let context = "The kitchen has a pot, a pan, salt, pepper, a stove and a fridge. ".repeat(6);
    model.generate(&ask(&context, "Name one thing.")).unwrap();
    let batch = [
        ask(&context, "What can boil water?"),
        ask(&context, "What is cold?"),
        ask(&context, "What is salty?"),
    ];
    let together = model.generate_batch(&batch).unwrap();
    for (request, generation) in batch.iter().zip(&together) {
        assert!(
            generation.stats.reused_prompt_tokens > 60,
            "reused {} of {}",
            generation.stats.reused_prompt_tokens,
            generation.stats.prompt_tokens
        );
        model.clear_prefix_cache();
        let fresh = model.generate(request).unwrap();
        assert_eq!(
            fresh.tokens, generation.tokens,
            "a shared prefix must not change the output"
        );
    }
}

#[test]
fn reserved_room_keeps_every_conversation_prefix_alive() {
    let mut model = llm(SMOLLM2);
    model.clear_prefix_cache();
    let contexts: Vec<String> = ["pots", "knives", "plates", "cups", "bowls", "spoons"]
        .iter()
        .map(|thing| format!("This is a long note about {thing}. ").repeat(8))
        .collect();
    model.reserve_prefix_cache(contexts.len() + 1);
    // Two calls per conversation in each round, all conversations in one batch.
    for round in 0..2 {
        let batch: Vec<GenerateRequest> = contexts
            .iter()
            .flat_map(|c| [ask(c, "Say yes."), ask(c, "Say no.")])
            .collect();
        let out = model.generate_batch(&batch).unwrap();
        if round == 1 {
            for g in &out {
                assert!(
                    g.stats.reused_prompt_tokens > 40,
                    "reused {}",
                    g.stats.reused_prompt_tokens
                );
            }
        }
    }
}

//! The steppable batch API (`engine::batch::Session`) on the real SmolLM2: sequences joining a
//! running batch, cancellation, chunked prefill, streamed text and stop strings, and the
//! number of forward passes a generation takes.

use retask::engine::batch::{Event, SeqId, Session};
use retask::engine::{GenerateOptions, GenerateRequest, Message, Prompt, SamplingOptions};
use retask::engine::{Generation, StopReason, TextGenerator};

use crate::support::models::{llm, SMOLLM2};

fn greedy(max_tokens: usize) -> GenerateOptions {
    GenerateOptions {
        max_tokens,
        sampling: SamplingOptions::greedy(),
        ..GenerateOptions::default()
    }
}

fn ask(q: &str, max_tokens: usize) -> GenerateRequest {
    GenerateRequest::chat(vec![Message::user(q)], greedy(max_tokens))
}

/// Steps until `id` finishes; returns its generation, its streamed text and the steps taken.
fn run_until_finished(session: &mut Session<'_>, id: SeqId) -> (Generation, String, usize) {
    let mut streamed = String::new();
    for steps in 1..10_000 {
        for event in session.step().unwrap() {
            match event {
                Event::Text { id: i, text } if i == id => streamed.push_str(&text),
                Event::Finished { id: i, generation } if i == id => {
                    return (generation, streamed, steps)
                }
                Event::Failed { id: i, error } if i == id => panic!("{error}"),
                _ => {}
            }
        }
    }
    panic!("sequence {id:?} never finished")
}

#[test]
fn a_sequence_joining_a_running_batch_decodes_as_it_would_alone() {
    let mut llm = llm(SMOLLM2);
    llm.clear_prefix_cache();
    let first = ask("Name three kitchen tools.", 24);
    let second = ask("What is a whisk for?", 12);
    let alone_first = llm.generate(&first).unwrap();
    llm.clear_prefix_cache();
    let alone_second = llm.generate(&second).unwrap();
    llm.clear_prefix_cache();

    let mut session = llm.session();
    let a = session.add(&first).unwrap();
    for _ in 0..5 {
        session.step().unwrap();
    }
    let b = session.add(&second).unwrap();
    assert_eq!(session.len(), 2);
    let (gen_b, streamed_b, _) = run_until_finished(&mut session, b);
    let (gen_a, _, _) = run_until_finished(&mut session, a);
    assert_eq!(gen_b.text, alone_second.text);
    assert_eq!(streamed_b, gen_b.text, "the deltas add up to the text");
    assert_eq!(gen_a.tokens, alone_first.tokens);
    assert!(session.is_empty());
}

#[test]
fn cancel_frees_a_sequence_and_the_others_go_on() {
    let mut llm = llm(SMOLLM2);
    llm.clear_prefix_cache();
    let keep = ask("Describe a frying pan.", 16);
    let alone = llm.generate(&keep).unwrap();
    llm.clear_prefix_cache();
    let mut session = llm.session();
    let a = session.add(&keep).unwrap();
    let b = session.add(&ask("Describe a kettle.", 64)).unwrap();
    for _ in 0..4 {
        session.step().unwrap();
    }
    let cancelled = session.cancel(b).expect("b is live");
    assert_eq!(cancelled.stats.stop_reason, StopReason::Cancelled);
    assert!(!cancelled.tokens.is_empty());
    assert!(session.cancel(b).is_none(), "already gone");
    assert_eq!(session.ids(), vec![a]);
    let (gen_a, _, _) = run_until_finished(&mut session, a);
    assert_eq!(gen_a.tokens, alone.tokens);
}

#[test]
fn chunked_prefill_gives_the_same_tokens() {
    let mut llm = llm(SMOLLM2);
    let request = ask(
        "List the steps to make a cup of tea, from filling the kettle to serving it.",
        12,
    );
    llm.clear_prefix_cache();
    let whole = llm.generate(&request).unwrap();
    llm.clear_prefix_cache();
    let mut session = llm.session();
    session.set_prefill_chunk(7);
    let id = session.add(&request).unwrap();
    let (chunked, _, steps) = run_until_finished(&mut session, id);
    // The attention over a chunk sums in another order than over the whole prompt, and the
    // int8 activations amplify that now and then, so later greedy tokens may flip at a near
    // tie; the first ones may not.
    assert_eq!(chunked.tokens[..4], whole.tokens[..4]);
    let prompt = chunked.stats.prompt_tokens;
    assert!(
        steps >= prompt.div_ceil(7),
        "{steps} steps for {prompt} tokens"
    );
}

#[test]
fn max_tokens_takes_exactly_that_many_forward_passes() {
    // The pass that would run the last sampled token is never made.
    let mut llm = llm(SMOLLM2);
    llm.clear_prefix_cache();
    let mut options = greedy(6);
    options.ignore_eos = true;
    let mut session = llm.session();
    let id = session
        .add(&GenerateRequest {
            prompt: Prompt::Raw("One, two, three,".into()),
            options,
        })
        .unwrap();
    let (g, _, steps) = run_until_finished(&mut session, id);
    assert_eq!(g.stats.stop_reason, StopReason::MaxTokens);
    assert_eq!(g.tokens.len(), 6);
    assert_eq!(steps, 6, "one pass for the prompt, one per further token");
}

#[test]
fn a_stop_string_is_never_streamed_even_in_part() {
    let mut llm = llm(SMOLLM2);
    llm.clear_prefix_cache();
    let mut options = greedy(40);
    options.stop_strings = vec![" five,".into()];
    let request = GenerateRequest {
        prompt: Prompt::Raw("Count in words: one, two, three,".into()),
        options,
    };
    let mut deltas = Vec::new();
    let g = llm
        .generate_streaming(&request, &mut |t| deltas.push(t.to_owned()))
        .unwrap();
    assert_eq!(g.stats.stop_reason, StopReason::StopString, "{:?}", g.text);
    assert_eq!(deltas.concat(), g.text);
    assert!(!g.text.contains("five"), "{:?}", g.text);
    assert!(
        deltas.iter().all(|d| !d.contains(" fiv")),
        "a prefix of the stop string was streamed: {deltas:?}"
    );
}

#[test]
fn invalid_requests_are_refused_without_disturbing_the_batch() {
    let mut llm = llm(SMOLLM2);
    llm.clear_prefix_cache();
    let mut session = llm.session();
    let a = session.add(&ask("Name a spoon.", 4)).unwrap();
    let empty = GenerateRequest {
        prompt: Prompt::Tokens(vec![]),
        options: greedy(4),
    };
    assert!(session.add(&empty).is_err());
    let out_of_vocab = GenerateRequest {
        prompt: Prompt::Tokens(vec![1, u32::MAX]),
        options: greedy(4),
    };
    let err = session.add(&out_of_vocab).unwrap_err();
    assert!(err.to_string().contains("vocabulary"), "{err}");
    assert_eq!(session.ids(), vec![a]);
    let (g, _, _) = run_until_finished(&mut session, a);
    assert_eq!(g.tokens.len(), 4);
}

//! The hook through which a grammar restricts decoding.
//!
//! The decode loop knows nothing about JSON or grammars: it asks a [`TokenConstraint`] whether
//! the token it sampled is allowed (the fast path) and only when it is not asks for the full
//! mask and samples again. Sampling first and masking on rejection yields exactly the masked
//! distribution: an allowed token `t` is drawn with `p(t) + P(reject) * p(t) / P(allowed) =
//! p(t) / P(allowed)`.

/// A grammar (or any other rule) that decides which tokens may come next.
pub trait TokenConstraint {
    /// Whether `token` may be appended now. Must not change the state.
    fn allows(&mut self, token: u32) -> bool;
    /// Writes `true` into `allowed[t]` for every token that may be appended now and `false` for
    /// the rest. `allowed.len()` is the model's vocabulary size (which may exceed the
    /// tokenizer's; ids past the tokenizer's vocabulary are never allowed).
    fn fill_mask(&mut self, allowed: &mut [bool]);
    /// Replaces `out` with the tokens that may be appended now, ascending, and returns `true`;
    /// or returns `false` when the constraint cannot list them (the loop then computes every
    /// logit and masks on rejection).
    fn allowed_tokens(&mut self, out: &mut Vec<u32>) -> bool {
        out.clear();
        false
    }
    /// Appends `token` (which was allowed) to the constrained output.
    fn commit(&mut self, token: u32) -> Result<(), ConstraintError>;
    /// Tokens the grammar forces next, if any, so the loop can append them without sampling.
    fn forced_tokens(&mut self) -> Vec<u32>;
    /// Whether the output is complete: the loop stops without sampling an end token.
    fn is_finished(&self) -> bool;
}

/// A constraint that cannot go on (a bug in the grammar engine or a token it rejected).
#[derive(Debug, thiserror::Error)]
#[error("constraint error: {0}")]
pub struct ConstraintError(pub String);

//! Offline LLM runtime (under construction).

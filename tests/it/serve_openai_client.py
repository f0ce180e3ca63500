"""The official `openai` package against `retask serve` (run by tests/it/serve_openai.rs).

Usage: python serve_openai_client.py CHAT_MODEL EMBEDDING_MODEL
with OPENAI_BASE_URL and OPENAI_API_KEY set. Prints one JSON object with what came back;
the Rust test makes the assertions.
"""

import json
import sys

import openai

chat_model, embedding_model = sys.argv[1], sys.argv[2]
client = openai.OpenAI(max_retries=0, timeout=300)
out = {"openai_version": openai.__version__}

out["models"] = sorted(m.id for m in client.models.list())

messages = [
    {"role": "system", "content": "You are a helpful kitchen assistant."},
    {"role": "user", "content": "Name three things you find in a kitchen."},
]
reply = client.chat.completions.create(
    model=chat_model, messages=messages, max_tokens=32, temperature=0, seed=1
)
out["chat"] = {
    "content": reply.choices[0].message.content,
    "role": reply.choices[0].message.role,
    "finish_reason": reply.choices[0].finish_reason,
    "prompt_tokens": reply.usage.prompt_tokens,
    "completion_tokens": reply.usage.completion_tokens,
    "total_tokens": reply.usage.total_tokens,
    "object": reply.object,
}

chunks, finish, usage = [], None, None
stream = client.chat.completions.create(
    model=chat_model,
    messages=messages,
    max_tokens=32,
    temperature=0,
    seed=1,
    stream=True,
    stream_options={"include_usage": True},
)
for chunk in stream:
    if chunk.usage is not None:
        usage = chunk.usage.completion_tokens
    for choice in chunk.choices:
        if choice.delta.content:
            chunks.append(choice.delta.content)
        if choice.finish_reason:
            finish = choice.finish_reason
out["stream"] = {"chunks": chunks, "finish_reason": finish, "completion_tokens": usage}

schema = {
    "type": "object",
    "properties": {
        "tool": {"type": "string", "enum": ["knife", "spoon", "pan"]},
        "steps": {
            "type": "array",
            "items": {"type": "string", "maxLength": 40},
            "minItems": 1,
            "maxItems": 3,
        },
    },
    "required": ["tool", "steps"],
    "additionalProperties": False,
}
structured = client.chat.completions.create(
    model=chat_model,
    messages=[{"role": "user", "content": "How do I cut an apple? Answer in JSON."}],
    max_tokens=200,
    temperature=0.7,
    seed=3,
    response_format={
        "type": "json_schema",
        "json_schema": {"name": "plan", "schema": schema, "strict": True},
    },
)
out["json_schema"] = {
    "document": json.loads(structured.choices[0].message.content),
    "finish_reason": structured.choices[0].finish_reason,
    "schema": schema,
}

anything = client.chat.completions.create(
    model=chat_model,
    messages=[
        {"role": "user", "content": 'Describe a cup in JSON with two keys: "name" and "colour".'}
    ],
    max_tokens=400,
    seed=4,
    response_format={"type": "json_object"},
)
# json_object mode guarantees JSON syntax, not brevity: a reply cut by max_tokens is not a
# document, and the server says so with finish_reason "length".
assert anything.choices[0].finish_reason == "stop", anything.choices[0]
out["json_object"] = json.loads(anything.choices[0].message.content)

texts = ["wash the cup in the sink", "put the pan on the stove"]
# The client asks for base64 by default and decodes it; float is the other encoding.
default = client.embeddings.create(model=embedding_model, input=texts)
floats = client.embeddings.create(
    model=embedding_model, input=texts[0], encoding_format="float"
)
out["embeddings"] = {
    "texts": texts,
    "vectors": [d.embedding for d in default.data],
    "float_vector": floats.data[0].embedding,
    "prompt_tokens": default.usage.prompt_tokens,
}

errors = {}
try:
    client.chat.completions.create(
        model="no-such-model", messages=messages, max_tokens=4
    )
except openai.BadRequestError as e:
    errors["unknown_model"] = {"status": e.status_code, "message": e.message}
try:
    openai.OpenAI(api_key="wrong-key", max_retries=0).models.list()
except openai.AuthenticationError as e:
    errors["wrong_key"] = {"status": e.status_code, "message": e.message}
out["errors"] = errors

print(json.dumps(out))

//! Properties of the embedder beyond matching the reference: packing, batching and threads do
//! not change a vector; the forward pass agrees with candle-transformers' BERT; bad model
//! directories give errors that name the file.

use crate::support::embed::{cosine, default_embedder, default_embedder_dir};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_transformers::models::bert::{BertModel, Config};
use retask::engine::embed::{BertEmbedder, EmbedError, Embedder, Pooling};

const TEXTS: [&str; 6] = [
    "Flip the pancake in the pan",
    "wash cooking pot in the kitchen sink",
    "Chop",
    "Makes tomato and egg stir-fry with rice, then washes the wok and the cutting board",
    "",
    "Add 2 cups of flour",
];

#[test]
fn vectors_are_unit_length_with_the_model_dimension() {
    let embedder = default_embedder(1);
    assert_eq!(embedder.dim(), 384);
    assert_eq!(embedder.pooling(), Pooling::Mean);
    for vector in embedder.embed(&TEXTS).unwrap() {
        assert_eq!(vector.len(), 384);
        let norm = vector.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "norm {norm}");
    }
}

#[test]
fn a_text_gets_the_same_vector_alone_in_a_batch_and_on_any_thread_count() {
    let one = default_embedder(1);
    let two = default_embedder(2);
    let batch = one.embed(&TEXTS).unwrap();
    // A batch big enough for the two-thread embedder to split it between threads.
    let many: Vec<&str> = TEXTS.iter().copied().cycle().take(60).collect();
    let split = two.embed(&many).unwrap();
    for (i, text) in TEXTS.iter().enumerate() {
        let alone = one.embed_one(text).unwrap();
        assert!(
            cosine(&alone, &batch[i]) > 0.99999,
            "{text:?}: alone vs batched"
        );
        for copy in split.iter().skip(i).step_by(TEXTS.len()) {
            assert!(cosine(&alone, copy) > 0.99999, "{text:?}: 1 vs 2 threads");
        }
    }
    assert!(one.embed(&[]).unwrap().is_empty());
}

#[test]
fn related_texts_score_higher_than_unrelated_ones() {
    let embedder = default_embedder(1);
    let v = embedder
        .embed(&[
            "Slice the tomatoes",
            "Cut the tomato into slices",
            "Fold the laundry",
        ])
        .unwrap();
    assert!(cosine(&v[0], &v[1]) > cosine(&v[0], &v[2]) + 0.2);
}

/// candle-transformers' BERT (padded batch, attention mask) with the same mean pooling, as a
/// second reference for the packed forward pass.
fn candle_transformers_embedding(texts: &[&str]) -> Vec<Vec<f32>> {
    let dir = default_embedder_dir();
    let config: Config =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let weights = [dir.join("model.safetensors")];
    // SAFETY: the store's files are not modified while the test runs.
    let vb =
        unsafe { VarBuilder::from_mmaped_safetensors(&weights, DType::F32, &Device::Cpu).unwrap() };
    let model = BertModel::load(vb, &config).unwrap();
    let mut tokenizer = tokenizers::Tokenizer::from_file(dir.join("tokenizer.json")).unwrap();
    tokenizer.with_padding(Some(tokenizers::PaddingParams::default()));
    let encodings = tokenizer.encode_batch(texts.to_vec(), true).unwrap();
    let rows = |f: fn(&tokenizers::Encoding) -> &[u32]| -> Tensor {
        let data: Vec<Vec<u32>> = encodings.iter().map(|e| f(e).to_vec()).collect();
        Tensor::new(data, &Device::Cpu).unwrap()
    };
    let (ids, mask) = (rows(|e| e.get_ids()), rows(|e| e.get_attention_mask()));
    let states = model
        .forward(&ids, &ids.zeros_like().unwrap(), Some(&mask))
        .unwrap();
    let mask = mask.to_dtype(DType::F32).unwrap().unsqueeze(2).unwrap();
    let summed = states.broadcast_mul(&mask).unwrap().sum(1).unwrap();
    summed
        .broadcast_div(&mask.sum(1).unwrap())
        .unwrap()
        .to_vec2()
        .unwrap()
}

#[test]
fn forward_pass_agrees_with_candle_transformers() {
    let texts: Vec<&str> = TEXTS.iter().copied().filter(|t| !t.is_empty()).collect();
    let ours = default_embedder(2).embed(&texts).unwrap();
    for (i, theirs) in candle_transformers_embedding(&texts).iter().enumerate() {
        let similarity = cosine(&ours[i], theirs);
        assert!(similarity > 0.99999, "{:?}: cosine {similarity}", texts[i]);
    }
}

/// A copy of the store's model directory with one file changed or removed.
fn altered_model(edit: impl FnOnce(&std::path::Path)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["config.json", "tokenizer.json", "model.safetensors"] {
        std::fs::copy(default_embedder_dir().join(name), dir.path().join(name)).unwrap();
    }
    edit(dir.path());
    dir
}

/// A copy of the store's model directory whose `config.json` has `from` replaced by `to`.
fn model_with_config_edit(from: &str, to: &str) -> tempfile::TempDir {
    altered_model(|d| {
        let path = d.join("config.json");
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(from), "config.json has no {from}");
        std::fs::write(path, text.replace(from, to)).unwrap();
    })
}

#[test]
fn a_missing_file_is_named() {
    let dir = altered_model(|d| std::fs::remove_file(d.join("tokenizer.json")).unwrap());
    let err = BertEmbedder::load(dir.path(), 1)
        .err()
        .expect("load must fail");
    assert!(matches!(err, EmbedError::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("tokenizer.json"), "{err}");
}

#[test]
fn an_unsupported_architecture_is_rejected_with_the_field() {
    let dir = model_with_config_edit("\"bert\"", "\"roberta\"");
    let err = BertEmbedder::load(dir.path(), 1)
        .err()
        .expect("load must fail");
    let message = err.to_string();
    assert!(
        message.contains("config.json")
            && message.contains("model_type")
            && message.contains("roberta"),
        "{message}"
    );
}

#[test]
fn weights_that_contradict_the_config_are_rejected() {
    let dir = model_with_config_edit("\"intermediate_size\": 1536", "\"intermediate_size\": 1024");
    let err = BertEmbedder::load(dir.path(), 1)
        .err()
        .expect("load must fail");
    let message = err.to_string();
    assert!(
        message.contains("model.safetensors") && message.contains("intermediate.dense"),
        "{message}"
    );
}

#[test]
fn sentence_transformers_side_files_set_the_limit_and_pooling() {
    let dir = altered_model(|d| {
        std::fs::write(
            d.join("sentence_bert_config.json"),
            r#"{"max_seq_length": 16}"#,
        )
        .unwrap();
        std::fs::create_dir(d.join("1_Pooling")).unwrap();
        std::fs::write(
            d.join("1_Pooling/config.json"),
            r#"{"pooling_mode_cls_token": true}"#,
        )
        .unwrap();
    });
    let embedder = BertEmbedder::load(dir.path(), 1).unwrap();
    assert_eq!(embedder.max_tokens(), 16);
    assert_eq!(embedder.pooling(), Pooling::Cls);
    let long = "one two three four five six seven eight nine ten eleven twelve thirteen fourteen fifteen sixteen";
    let (ids, truncated) = embedder.tokenize(&[long, "short"]).unwrap();
    assert_eq!((ids[0].len(), truncated), (16, vec![0]));
}

#[test]
fn token_ids_the_model_cannot_embed_are_an_error_naming_the_text() {
    let embedder = default_embedder(1);
    let (mut ids, _) = embedder.tokenize(&["Chop", "Add 2 cups of flour"]).unwrap();
    assert_eq!(embedder.embed_tokens(&ids).unwrap().len(), 2);
    let vocab = embedder.config().vocab_size as u32;
    ids[1][1] = vocab;
    let err = embedder.embed_tokens(&ids).unwrap_err();
    assert!(
        matches!(err, EmbedError::Tokens { index: 1, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains(&vocab.to_string()), "{err}");
    let too_long = vec![vec![101u32; embedder.max_tokens() + 1]];
    let err = embedder.embed_tokens(&too_long).unwrap_err();
    assert!(err.to_string().contains("tokens"), "{err}");
    assert!(embedder.embed_tokens(&[vec![]]).is_err());
}

#[test]
fn a_config_with_a_zero_width_is_rejected_with_the_field() {
    let dir = model_with_config_edit("\"intermediate_size\": 1536", "\"intermediate_size\": 0");
    let err = BertEmbedder::load(dir.path(), 1)
        .err()
        .expect("load must fail");
    let message = err.to_string();
    assert!(
        message.contains("config.json") && message.contains("intermediate_size"),
        "{message}"
    );
}

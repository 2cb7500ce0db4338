"""Policies: models + normalisation -> action chunks (SPEC 2; STYLE: policies use models and data).

    fawam_policy  FawamPolicy.from_pretrained(dir) / reset() / predict_chunk(obs)
    checkpoint    the checkpoint directory format (config.json + model.safetensors + normalizer.json)
"""

"""Policies: models + normalisation -> action chunks (SPEC 2; STYLE: policies use models and data).

    base                ChunkPolicy: what every learned policy shares (checks, from_pretrained, reset,
                        fork, un-normalising); a policy type is a subclass of it
    fawam_policy        FawamPolicy.from_pretrained(dir) / reset() / predict_chunk(obs)
    vla_policy          VlaPolicy: the pi-style VLA baselines (pi0.5-, ForceVLA-, TA-VLA-style), same interface
    observation         the input checks (and the finite-chunk check) every learned policy shares
    residual_corrector  LearnedCorrector.from_pretrained(dir) / reset() / step(...): the stage-3
                        corrector, and corrector_features, the one builder of its inputs
    scripted            ScriptedChunkPolicy: a scripted expert as an open-loop chunk policy
    load                load_policy(spec, env): `scripted:<mode>` or a checkpoint directory, its class
                        by the config's policy type (POLICY_TYPES, policy_type_of)
    checkpoint          the checkpoint directory format (config.json + model.safetensors + normalizer.json)
"""

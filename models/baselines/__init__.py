"""The baselines of Supp. S4.6, trained and sampled through the same CLI as our models.

Modules by role:

    interaction      wrist–object distances, contact flags, soft contact / penetration losses
                     (both baselines)
    sketch2anim      Sketch2Anim-INT: frozen latent U-Net + keypose adapter F_kf + trajectory
                     ControlNet F_tr shared across entities (its docstring lists every difference
                     from our teacher)
    retrieval        RetrievAdapt's motion encoder (1280-d), storyboard proxy motion, cosine retrieval
    retimer          RetrievAdapt's DTW re-timing (dtaidistance)
    tuner            RetrievAdapt's keyframe-window DDIM tuner, overlap blend, velocity MLP
    retrieval_adapt  RetrievAdapt assembled: joint loss and the sampling chain
"""

"""BYOL-Drive for drivelab: "Representation Learning for Vision-Based Autonomous Driving via
Probabilistic World Modeling" (Chen, Liu, Hu, Machines 2025; docs/papers.md).

- :mod:`.encoder`: E_θ, image -> BEV-space features -> spatial diagonal Gaussian (μ_t, σ_t)
  (Sec. 4.1.1), on the lift of :mod:`.lift` and the backbone of :mod:`.backbone`;
- :mod:`.world_model`: the recurrent P_φ, the action-conditioned U_φ and the EMA target E_ξ
  (Sec. 4.1.2, Algorithm 1);
- :mod:`.losses`: L_pred (2-Wasserstein), L_BeV and L_policy (Sec. 4.2);
- :mod:`.gaussian`: the closed forms (reparameterisation, W2, EMA and its τ schedule).
"""

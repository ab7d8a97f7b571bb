"""The Phase I gradient step with less around its matrix work (issue 17).

Three pieces, each giving the numbers of the plain implementation within float rounding
(``tests/test_speed_equivalence.py`` compares whole steps against ``bench/_reference.py``):

- :func:`gru_last_hidden` (CPU): the encoder's one-layer GRU over the window as one autograd
  node with a hand-written backward. The input projection runs once over all ``B * L`` rows,
  each step works on cache-sized (B, H) blocks, the first step skips its product with
  ``h_0 = 0``, the weight gradients come from one matrix product each over all steps (autograd
  of ``nn.GRU`` on the CPU walks ~20 nodes and two weight products per step), and no gradient
  is computed for the inputs (data) unless asked. On CUDA, ``nn.GRU`` (cuDNN) runs instead.
- :func:`phase1_forward`: encoder, ``z ~ q``, the closed-loop decoder over the ``B * L`` known
  states and the prior, with the same modules and parameters (state-dict keys unchanged). The
  decoder's first layer splits ``W [s; z]`` into ``W_s s + W_z z``, so ``z`` is projected once
  per window, not once per step, and nothing is concatenated or repeated; each LeakyReLU runs in
  place on the BatchNorm output; each observation normaliser selects its features before it
  normalises, and the decoder and prior reuse the encoder's normalised states when their
  statistics are the same (they always are after ``set_obs_normalization``).
- :class:`FlatRAdam`: ``torch.optim.RAdam`` (same state dict, same options) whose step updates
  one flat buffer of all moments with 6 passes (the for-loop RAdam: ~15 small ops per
  parameter tensor, 60 tensors); it falls back to torch's step for options it does not cover.

The public inference paths (``SkillModel.encode/decode/reconstruct/prior_params``, Phase II)
are untouched. Measured: ``bench/results/pretrain_throughput.md``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.nn import functional as F
from torch.optim.optimizer import _get_scalar_dtype

from sb3_helios.skills.networks import ObsNormalizer


# ------------------------------------------------------------------------------------ GRU
class _GRULastHidden(torch.autograd.Function):
    """h_L of a one-layer GRU (h_0 = 0) over ``x`` (B, L, I), PyTorch's gate equations.

    ``r, z = sigmoid(W_i{r,z} x + b_i{r,z} + W_h{r,z} h + b_h{r,z})``,
    ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``, ``h' = n + z * (h - n)``.

    Each step's tensors are (B, H) blocks that stay in cache; the weight gradients come from
    one product over all steps each.
    """

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor,
                b_ih: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
        batch, length, _ = x.shape
        hidden = w_hh.shape[1]
        two = 2 * hidden
        # Input projection of every step at once, laid out (L, B, 3H) so each step is contiguous.
        x_steps = x.transpose(0, 1).reshape(length * batch, -1)
        gi = torch.addmm(b_ih, x_steps, w_ih.t()).view(length, batch, 3 * hidden)
        hs = x.new_empty(length + 1, batch, hidden)  # h_0 .. h_L
        hs[0].zero_()
        gh_all = x.new_empty(length, batch, 3 * hidden)
        rz_all = x.new_empty(length, batch, two)
        n_all = x.new_empty(length, batch, hidden)
        w_hh_t = w_hh.t()
        for t in range(length):
            gh = gh_all[t]
            if t == 0:  # h_0 = 0: W_hh h_0 + b_hh = b_hh
                gh.copy_(b_hh.expand_as(gh))
            else:
                torch.addmm(b_hh, hs[t], w_hh_t, out=gh)
            rz = torch.add(gh[:, :two], gi[t, :, :two], out=rz_all[t]).sigmoid_()
            n = torch.addcmul(gi[t, :, two:], gh[:, two:], rz[:, :hidden], out=n_all[t]).tanh_()
            torch.lerp(n, hs[t], rz[:, hidden:], out=hs[t + 1])
        ctx.save_for_backward(x_steps, w_ih, w_hh, hs, rz_all, n_all, gh_all)
        ctx.input_shape = x.shape
        return hs[length].clone()

    @staticmethod
    def backward(ctx: Any, grad_h: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x_steps, w_ih, w_hh, hs, rz_all, n_all, gh_all = ctx.saved_tensors
        length, batch, hidden = n_all.shape
        two = 2 * hidden
        d_gh = x_steps.new_empty(length, batch, 3 * hidden)  # d (W_hh h + b_hh) per step
        d_n = x_steps.new_empty(length, batch, hidden)  # d (pre-tanh n) = d of the input gate n
        dh = grad_h.contiguous()
        for t in range(length - 1, -1, -1):
            rz = rz_all[t]
            r, z = rz[:, :hidden], rz[:, hidden:]
            n = n_all[t]
            one_m_z = 1 - z
            # h = n + z (h_prev - n): dn = dh (1 - z); through tanh: * (1 - n^2).
            dn = torch.mul(dh * one_m_z, 1 - n * n, out=d_n[t])
            dgh = d_gh[t]
            torch.mul(dn * gh_all[t, :, two:], r * (1 - r), out=dgh[:, :hidden])  # d a_r
            torch.mul(dh * (hs[t] - n), z * one_m_z, out=dgh[:, hidden:two])  # d a_z
            torch.mul(dn, r, out=dgh[:, two:])  # d (W_hn h + b_hn)
            if t > 0:  # the gradient of h_0 (= 0) is not needed
                dh = torch.addmm(dh * z, dgh, w_hh)
        rows = length * batch
        d_gh2, d_n2 = d_gh.view(rows, 3 * hidden), d_n.view(rows, hidden)
        # h_0 = 0 adds nothing to W_hh's gradient: skip the first step's rows.
        grad_w_hh = d_gh2[batch:].t() @ hs[1:length].reshape(rows - batch, hidden)
        grad_b_hh = d_gh2.sum(0)
        # The input gates' gradient: r and z as the hidden gates', n its own.
        grad_w_ih = w_ih.new_empty(w_ih.shape)
        torch.mm(d_gh2[:, :two].t(), x_steps, out=grad_w_ih[:two])
        torch.mm(d_n2.t(), x_steps, out=grad_w_ih[two:])
        grad_b_ih = torch.cat([grad_b_hh[:two], d_n2.sum(0)])
        grad_x = None
        if ctx.needs_input_grad[0]:
            d_gi = torch.cat([d_gh2[:, :two], d_n2], dim=1)
            batch_, length_, _ = ctx.input_shape
            grad_x = (d_gi @ w_ih).view(length, batch, -1).transpose(0, 1)
        return grad_x, grad_w_ih, grad_w_hh, grad_b_ih, grad_b_hh


def gru_last_hidden(rnn: nn.GRU, x: torch.Tensor) -> torch.Tensor:
    """The last hidden state of ``rnn`` (one layer, batch first, h_0 = 0) over ``x`` (B, L, I)."""
    return _GRULastHidden.apply(x, rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)


def _fast_gru_fits(rnn: nn.Module) -> bool:
    return (isinstance(rnn, nn.GRU) and rnn.num_layers == 1 and rnn.bias and rnn.batch_first
            and not rnn.bidirectional and getattr(rnn, "proj_size", 0) == 0)


# ------------------------------------------------------------------------------------ forward
def _normalize(norm: ObsNormalizer, obs: torch.Tensor) -> torch.Tensor:
    """``norm(obs)`` with the feature selection first (the same values on fewer entries)."""
    if norm.features is None:
        return (obs - norm.mean) / norm.std
    f = norm.features
    return (obs.index_select(-1, f) - norm.mean.index_select(0, f)) / norm.std.index_select(0, f)


def _run_mlp(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` with each LeakyReLU applied in place on the output of the layer before it.

    The layer before is a BatchNorm1d (whose backward needs its input, not its output) or a
    Linear (which keeps its input): the same values without one more B x H tensor per layer.
    """
    for layer in net:
        if isinstance(layer, nn.LeakyReLU):
            x = F.leaky_relu(x, layer.negative_slope, inplace=True)
        else:
            x = layer(x)
    return x


def _same_normalizer(a: ObsNormalizer, b: ObsNormalizer) -> bool:
    if (a.features is None) != (b.features is None):
        return False
    if a.features is not None and not torch.equal(a.features, b.features):
        return False
    return torch.equal(a.mean, b.mean) and torch.equal(a.std, b.std)


def phase1_forward(model: Any, states: torch.Tensor, actions: torch.Tensor,
                   noise: torch.Tensor | None = None, decoder_rest: Any = None,
                   prior_net: Any = None) -> tuple[torch.Tensor, ...]:
    """(mu, log_std, z, recon, prior_mu, prior_log_std) of one training batch.

    The values of ``encode``, ``mu + exp(log_std) * noise``, ``reconstruct`` and ``prior_params``
    (within float rounding), in fewer and larger ops. ``noise`` defaults to ``randn_like(mu)``
    (the plain step's draw).
    """
    enc, dec, prior = model.encoder, model.decoder, model.prior
    length = actions.shape[1]
    window = states[:, :length]
    ns_enc = _normalize(enc.obs_norm, window)
    # Encoder: q(z | s, a).
    x = torch.cat([actions, ns_enc], dim=-1) if enc.use_states else actions
    if x.device.type == "cpu" and _fast_gru_fits(enc.rnn):  # on CUDA, nn.GRU is cuDNN's fused kernel
        last = gru_last_hidden(enc.rnn, x)
    else:
        last = enc.rnn(x)[0][:, -1]
    mu, log_std = enc.head(last).chunk(2, dim=-1)
    log_std = log_std.clamp(*enc.log_std_bounds)
    if noise is None:
        noise = torch.randn_like(mu)
    z = mu + torch.exp(log_std) * noise
    # Decoder p(a | z, s) on all B x L known states; first layer split into its s and z columns.
    ns_dec = ns_enc if _same_normalizer(dec.obs_norm, enc.obs_norm) else _normalize(dec.obs_norm, window)
    first = dec.net[0]
    rest = decoder_rest
    n_obs = ns_dec.shape[-1]
    h = torch.matmul(ns_dec, first.weight[:, :n_obs].t())
    hz = torch.addmm(first.bias, z, first.weight[:, n_obs:].t())
    h = h.add_(hz[:, None]).reshape(-1, h.shape[-1])  # (the product's backward keeps its inputs only)
    out = rest(h) if rest is not None else _run_mlp(dec.net[1:], h)
    recon = (torch.tanh(out) if dec.squash else out).reshape(actions.shape)
    # Prior p(z | s_0).
    if _same_normalizer(prior.obs_norm, enc.obs_norm):
        ns_prior = ns_enc[:, 0]
    else:
        ns_prior = _normalize(prior.obs_norm, states[:, 0])
    prior_out = prior_net(ns_prior) if prior_net is not None else _run_mlp(prior.net, ns_prior)
    prior_mu, prior_log_std = prior_out.chunk(2, dim=-1)
    prior_log_std = prior_log_std.clamp(*prior.log_std_bounds)
    return mu, log_std, z, recon, prior_mu, prior_log_std


# ------------------------------------------------------------------------------------ RAdam
class FlatRAdam(torch.optim.RAdam):
    """``torch.optim.RAdam`` whose step works on one flat buffer of moments.

    Element by element the for-loop RAdam's arithmetic (``foreach=False``), with the scalar
    factors of the update folded into one (the same numbers within ~1 ulp); the state dict is torch's (``step``, ``exp_avg``, ``exp_avg_sq`` per
    parameter; the moments are views of the flat buffers), so checkpoints load either way. The
    flat path covers one parameter group of dense float tensors on one device without
    ``weight_decay``, ``maximize``, ``capturable``, ``differentiable``, and every parameter with a
    gradient; anything else runs torch's step.
    """

    def __init__(self, params: Any, **kwargs: Any) -> None:
        kwargs.setdefault("foreach", False)
        super().__init__(params, **kwargs)
        self._flat: dict[str, Any] | None = None

    # -- the flat buffers
    def _flat_ok(self) -> bool:
        if len(self.param_groups) != 1:
            return False
        group = self.param_groups[0]
        if (group["weight_decay"] != 0 or group["maximize"] or group["capturable"] or group["differentiable"]
                or torch.is_tensor(group["lr"])):
            return False
        params = group["params"]
        if not params:
            return False
        dev, dtype = params[0].device, params[0].dtype
        for p in params:
            g = p.grad
            if g is None or g.is_sparse or p.device != dev or p.dtype != dtype or not p.dtype.is_floating_point:
                return False
        return True

    def _flat_state(self) -> dict[str, Any] | None:
        """The flat moments, (re)built from ``self.state`` when it is not ours (new, loaded, or after a fallback)."""
        params = self.param_groups[0]["params"]
        flat = self._flat
        if flat is not None and flat["params"] == [id(p) for p in params]:
            ok = True
            for p, ea, eas, st in zip(params, flat["exp_avg"], flat["exp_avg_sq"], flat["steps"]):
                s = self.state.get(p)
                if not s or s.get("exp_avg") is not ea or s.get("exp_avg_sq") is not eas or s.get("step") is not st:
                    ok = False
                    break
            if ok:
                return flat
        states = [self.state.get(p) for p in params]
        fresh = all(not s for s in states)
        if not fresh and not all(s and {"step", "exp_avg", "exp_avg_sq"} <= set(s) for s in states):
            return None
        if not fresh:
            steps = {float(s["step"]) for s in states}
            if len(steps) != 1 or any(s["step"].requires_grad or s["step"].device.type != "cpu" for s in states):
                return None
        numels = [p.numel() for p in params]
        total = sum(numels)
        p0 = params[0]
        exp_avg = torch.zeros(total, dtype=p0.dtype, device=p0.device)
        exp_avg_sq = torch.zeros(total, dtype=p0.dtype, device=p0.device)
        ea_views = [v.view_as(p) for v, p in zip(exp_avg.split(numels), params)]
        eas_views = [v.view_as(p) for v, p in zip(exp_avg_sq.split(numels), params)]
        step_ts = []
        for p, s, ea, eas in zip(params, states, ea_views, eas_views):
            if fresh:
                st = torch.tensor(0.0, dtype=_get_scalar_dtype())
            else:
                ea.copy_(s["exp_avg"])
                eas.copy_(s["exp_avg_sq"])
                st = s["step"]
            self.state[p] = {"step": st, "exp_avg": ea, "exp_avg_sq": eas}
            step_ts.append(st)
        self._flat = flat = {
            "params": [id(p) for p in params], "numels": numels, "exp_avg_flat": exp_avg,
            "exp_avg_sq_flat": exp_avg_sq, "exp_avg": ea_views, "exp_avg_sq": eas_views, "steps": step_ts,
        }
        return flat

    @torch.no_grad()
    def step(self, closure: Any = None) -> Any:  # noqa: D102
        if closure is not None or not self._flat_ok():
            # torch's step (on the same state tensors); a parameter it skips (no gradient) falls
            # behind in ``step``, so the flat path re-checks the state before its next step.
            self._flat = None
            return super().step(closure)
        flat = self._flat_state()
        if flat is None:
            self._flat = None
            return super().step(closure)
        group = self.param_groups[0]
        params = group["params"]
        beta1, beta2 = group["betas"]
        lr, eps = float(group["lr"]), group["eps"]
        grad = torch.cat([p.grad.reshape(-1) for p in params])
        steps = flat["steps"]
        torch._foreach_add_(steps, 1)
        step = float(steps[0])
        exp_avg, exp_avg_sq = flat["exp_avg_flat"], flat["exp_avg_sq_flat"]
        # _single_tensor_radam, on the flat buffers.
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction1 = 1 - beta1**step
        bias_correction2 = 1 - beta2**step
        rho_inf = 2 / (1 - beta2) - 1
        rho_t = rho_inf - 2 * step * (beta2**step) / bias_correction2
        # p -= exp_avg / bc1 * lr * sqrt(bc2) / (sqrt(exp_avg_sq) + eps) * rect, with the scalars
        # folded into one factor (torch multiplies them in one by one: ~1 ulp apart).
        moments = [u.view_as(p) for u, p in zip(flat["exp_avg"], params)]
        if rho_t > 5.0:
            rect = ((rho_t - 4) * (rho_t - 2) * rho_inf / ((rho_inf - 4) * (rho_inf - 2) * rho_t)) ** 0.5
            denom = exp_avg_sq.sqrt().add_(eps).split(flat["numels"])
            torch._foreach_addcdiv_(params, moments, [d.view_as(p) for d, p in zip(denom, params)],
                                    value=-lr * rect * bias_correction2**0.5 / bias_correction1)
        else:
            torch._foreach_add_(params, moments, alpha=-lr / bias_correction1)
        return None


def make_optimizer(params: Any, lr: float, weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """Phase I's optimiser: :class:`FlatRAdam` (torch's RAdam and its state dict, faster steps)."""
    return FlatRAdam(params, lr=lr, weight_decay=weight_decay)



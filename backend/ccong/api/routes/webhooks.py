"""Webhooks of an agency: its signing secret, and the delivery attempts of an analysis's, a sweep's or a study's
webhook."""

from __future__ import annotations

from fastapi import APIRouter

from ccong.api.deps import RepoDep
from ccong.api.http.errors import not_found
from ccong.api.schemas.webhooks import WebhookDeliveries, WebhookSecret
from ccong.api.services.webhooks import deliveries

router = APIRouter(tags=["webhooks"])


@router.get("/webhooks/secret", response_model=WebhookSecret,
            summary="Your agency's webhook secret: verify Ccong-Signature with it (HMAC-SHA256 of '<t>.<body>')")
def get_webhook_secret(repo: RepoDep) -> WebhookSecret:
    return WebhookSecret(secret=repo.webhook_secret())


@router.post("/webhooks/secret/rotate", response_model=WebhookSecret,
             summary="A new webhook secret; deliveries from now on are signed with it")
def rotate_webhook_secret(repo: RepoDep) -> WebhookSecret:
    return WebhookSecret(secret=repo.rotate_webhook_secret())


@router.get("/analyses/{analysis_id}/webhooks", response_model=WebhookDeliveries,
            summary="The webhook of an analysis: its state and every delivery attempt")
def list_analysis_webhooks(analysis_id: str, repo: RepoDep) -> WebhookDeliveries:
    a = repo.get_analysis(analysis_id)
    if a is None:
        raise not_found("analysis", analysis_id)
    return deliveries(repo, "analysis", analysis_id, a.webhook_state)


@router.get("/sweeps/{sweep_id}/webhooks", response_model=WebhookDeliveries,
            summary="The webhook of a sweep: its state and every delivery attempt")
def list_sweep_webhooks(sweep_id: str, repo: RepoDep) -> WebhookDeliveries:
    sweep = repo.get_sweep(sweep_id)
    if sweep is None:
        raise not_found("sweep", sweep_id)
    return deliveries(repo, "sweep", sweep_id, sweep.webhook_state)


@router.get("/studies/{study_id}/webhooks", response_model=WebhookDeliveries,
            summary="The webhook of a study (study.ended, once every day has ended): its state and every attempt")
def list_study_webhooks(study_id: str, repo: RepoDep) -> WebhookDeliveries:
    study = repo.get_study(study_id)
    if study is None:
        raise not_found("study", study_id)
    return deliveries(repo, "study", study_id, study.webhook_state)

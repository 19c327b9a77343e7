"""Run groups (sweeps): the names the Compare page offers, with their run counts."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from server.api.deps import SessionDep
from server.store import crud

router = APIRouter(prefix="/groups", tags=["compare"])


class GroupPublic(BaseModel):
    """One run group: its name, how many runs it has, and how many are in each status."""

    group: str
    count: int
    by_status: dict[str, int]


@router.get("")
def list_groups(session: SessionDep) -> list[GroupPublic]:
    """Every non-empty group name with its run counts, by name."""
    return [GroupPublic(**g) for g in crud.list_groups(session)]

"""The audit trail reads in words (issue 23): an exercise as a therapist says it (it read
"center = 0 = 0, 1 = 0.45"), fields by name with units, and at 768 px words wrap whole (a
column squeezed to break "username" as "userna me" no more)."""

from __future__ import annotations

from playwright.sync_api import Page, expect

from server.audit.service import record
from server.auth.models import User
from tests.server.insight_sessions import add_rig
from tests.web.conftest import Stack, sign_in
from tests.web.test_admin import _patient, _therapist_api
from tests.web.widths import each_width, screenshot

#: Words of the audit table drawn on more than one line (a word broken inside; a hyphen or a
#: dash is a place to wrap).
_BROKEN = """() => {
  const table = document.querySelector('[data-testid=audit-table]');
  const walk = document.createTreeWalker(table, NodeFilter.SHOW_TEXT);
  const broken = [];
  for (let n = walk.nextNode(); n; n = walk.nextNode()) {
    for (const m of n.textContent.matchAll(/[^\\s\\-–—]+/g)) {
      const r = document.createRange();
      r.setStart(n, m.index); r.setEnd(n, m.index + m[0].length);
      const tops = new Set([...r.getClientRects()].map((x) => Math.round(x.top)));
      if (tops.size > 1) broken.push(m[0]);
    }
  }
  return broken;
}"""


def test_the_audit_trail_reads_in_words_and_wraps_whole_words(stack: Stack, tab: Page) -> None:
    rig = add_rig(stack.app.state.db)
    with _therapist_api(stack) as client:
        pid = _patient(client, "AW-1", "Grace Hopper", 0.03)
        r = client.post("/api/sessions", json={"patient_id": pid, "rig_id": rig, "start": False})
        assert r.status_code == 201, r.text
    with stack.app.state.db.writer() as db:  # a user's change: long names and values
        tina = db.query(User).filter_by(username="tina").one()
        record(db, tina, "user_updated", entity="user", entity_id=tina.id,
               old={"username": "therapist_username", "full_name": "Tina Therapist"},
               new={"username": "senior_therapist_username", "full_name": "Tina Therapeutics"},
               reason="renamed after the department's reorganisation")  # fmt: skip
        db.commit()
    sign_in(tab, stack.base, path="/audit")
    for width in each_width(tab):
        row = tab.locator("[data-testid=audit-row][data-action=session_created]")
        expect(row.get_by_test_id("change-exercise")).to_have_text(
            "exercise: circle, radius 10.0 cm, centre (0.0, 45.0) cm, 8 s per repetition"
        )
        expect(row.get_by_test_id("change-patient_id")).to_have_text(f"patient: {pid}")
        expect(row.get_by_test_id("change-a_h")).to_have_text("a_h: 3.0 cm")
        created = tab.locator("[data-testid=audit-row][data-action=patient_created]")
        expect(created.get_by_test_id("change-stage_id")).to_contain_text("stage: S1 ")
        expect(created.get_by_test_id("change-affected_side")).to_contain_text("affected side:")
        assert "= 0 =" not in tab.get_by_test_id("audit-table").inner_text()
        assert tab.evaluate(_BROKEN) == [], width
        screenshot(tab, f"audit-words-{width}")

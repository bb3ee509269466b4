// One patient: profile, stage, the a_h control (cm) with the radii and k_p(r) drawn as it
// moves, saving with a reason, the audited history of parameter changes, the recommended
// next a_h (approve = one audited change; dismiss), their sessions.
import { useState } from "preact/hooks";
import { api, data, type Patient } from "../api";
import { cm } from "../regions";
import { navigate } from "../router";
import { ErrorBox, Loading, useLoad } from "../ui";
import { PatientForm } from "./patients";
import { AhControl } from "./patient/band";
import { History, Sessions } from "./patient/history";
import { RecommendationCard } from "./patient/recommendation";

export function PatientPage({ patientId }: { patientId: number }) {
  const [version, setVersion] = useState(0);
  const [note, setNote] = useState("");
  const [editing, setEditing] = useState(false);
  const [error, setError] = useState<unknown>(null);
  const patient = useLoad(async () => data(await api.GET("/api/patients/{patient_id}", { params: { path: { patient_id: patientId } } })), [patientId, version]);
  const stages = useLoad(async () => data(await api.GET("/api/stages")), []);
  const p = patient.value;
  const saved = (_: Patient, text: string) => {
    setNote(text);
    setEditing(false);
    setVersion((v) => v + 1);
  };
  const archive = async () => {
    if (!p) return;
    try {
      const path = p.archived ? "/api/patients/{patient_id}/unarchive" : "/api/patients/{patient_id}/archive";
      data(await api.POST(path, { params: { path: { patient_id: p.id } } }));
      saved(p, p.archived ? "The patient is back in the list." : "Archived: the patient leaves the list, the history stays.");
    } catch (e) {
      setError(e);
    }
  };
  if (patient.error) return <main><ErrorBox error={patient.error} /></main>;
  if (!p) return <main><Loading what="the patient" /></main>;
  return (
    <main>
      <div class="title-row">
        <h1>
          {p.name} <span class="muted">{p.code}</span>
        </h1>
        <div class="row">
          <button type="button" onClick={() => navigate(`/sessions/new?patient=${p.id}`)} disabled={p.archived} data-testid="start-session">
            Start a session
          </button>
          <a class="button secondary" href={`/patients/${p.id}/progress`}>
            Progress
          </a>
        </div>
      </div>
      {note && (
        <p class="notice" role="status" data-testid="patient-notice">
          {note}
        </p>
      )}
      <ErrorBox error={error} />
      <section class="card profile" aria-labelledby="profile-title">
        <h2 id="profile-title">Profile</h2>
        <dl class="facts">
          <div class="wide">
            <dt>Recovery stage</dt>
            <dd data-testid="stage">
              {p.stage_code} — {p.stage_name}
              {p.stage_description && (
                <span class="stage-meaning" data-testid="stage-meaning">
                  : {p.stage_description}
                  {p.a_h != null && <span class="muted"> (this patient's own a_h, {cm(p.a_h)}, replaces the stage's)</span>}
                </span>
              )}
            </dd>
          </div>
          <div><dt>Affected side</dt><dd>{p.affected_side}</dd></div>
          <div><dt>Date of birth</dt><dd>{p.date_of_birth ?? "—"}</dd></div>
          <div><dt>Diagnosis</dt><dd>{p.diagnosis || "—"}</dd></div>
          <div><dt>Notes</dt><dd>{p.notes || "—"}</dd></div>
          {p.archived && <div><dt>Status</dt><dd>archived</dd></div>}
        </dl>
        <div class="row">
          <button type="button" class="secondary" onClick={() => setEditing(!editing)} aria-expanded={editing}>
            {editing ? "Close the form" : "Edit the profile"}
          </button>
          <button type="button" class="secondary" onClick={archive}>
            {p.archived ? "Unarchive" : "Archive"}
          </button>
        </div>
        {editing && stages.value && <PatientForm stages={stages.value} patient={p} onSaved={(x) => saved(x, "Profile saved.")} />}
      </section>
      <AhControl key={p.id} patient={p} onSaved={saved} />
      <RecommendationCard patient={p} version={version} onApplied={saved} />
      <History patientId={p.id} version={version} stages={stages.value ?? []} />
      <Sessions patientId={p.id} />
    </main>
  );
}

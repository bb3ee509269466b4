// The a_h control of a patient's page: the field (cm) and slider with the radii and k_p(r)
// drawn as it moves, the bands' legend, saving with a reason.
import { useEffect, useMemo, useRef, useState } from "preact/hooks";
import { api, data, type Patient, type Regions } from "../../api";
import { AhSlider } from "../../ahslider";
import { Chart } from "../../chart";
import { A_H_MAX_CM, REGION_BANDS, REGION_COLOURS, cm, cmAh, parseAhCm, stiffness } from "../../regions";
import { ErrorBox, inView } from "../../ui";
import { GLOSSARY } from "../../api/glossary";

const BEYOND_A_T = "rgba(143,29,34,0.22)";

export function useRegions(params: Record<string, unknown>, a_h: number) {
  const [regions, setRegions] = useState<Regions | null>(null);
  const [error, setError] = useState<unknown>(null);
  const seq = useRef(0);
  useEffect(() => {
    const n = ++seq.current;
    const t = setTimeout(async () => {
      try {
        const query = { a_h, a: Number(params.a), p: Number(params.p), h_t: Number(params.h_t), k1: Number(params.k1), a_r_reading: params.a_r_reading as "paper" | "exact" };
        const r = data(await api.GET("/api/regions", { params: { query } }));
        if (n === seq.current) {
          setRegions(r);
          setError(null);
        }
      } catch (e) {
        if (n === seq.current) setError(e);
      }
    }, 40);
    return () => clearTimeout(t);
  }, [a_h, params]);
  return { regions, error };
}

function StiffnessChart({ regions }: { regions: Regions }) {
  const p = regions.params as Record<string, number>;
  const rMax = Math.max(0.05, regions.a_t * 1.25);
  const plotData = useMemo(() => {
    const n = 300;
    const r: number[] = [];
    const k: number[] = [];
    for (let i = 0; i <= n; i++) {
      const x = (rMax * i) / n;
      r.push(x * 100);
      k.push(stiffness(x, regions.a_h, p.a, p.k1));
    }
    return [r, k] as [number[], number[]];
  }, [regions]);
  const bands = [
    { from: 0, to: regions.a_h * 100, colour: REGION_BANDS.hdr },
    { from: regions.a_h * 100, to: regions.a_r * 100, colour: REGION_BANDS.rdr },
    { from: regions.a_r * 100, to: regions.a_t * 100, colour: REGION_BANDS.ssr },
    { from: regions.a_t * 100, to: rMax * 100, colour: BEYOND_A_T },
  ];
  return (
    <Chart
      title="Restoring stiffness k_p by distance from the path, with the bands"
      testId="stiffness-chart"
      data={plotData}
      series={[{ label: "k_p (N/m)", stroke: "#1f2937", width: 2 }]}
      xLabel="distance from the path (cm)"
      yLabel="k_p (N/m)"
      xBands={bands}
      xRange={[0, rMax * 100]}
      height={220}
    />
  );
}

function Radii({ regions }: { regions: Regions }) {
  const rows: [string, number, string, string][] = [
    ["a_h", regions.a_h, GLOSSARY.radii.a_h, REGION_COLOURS[0]],
    ["a_i", regions.a_i, GLOSSARY.radii.a_i, REGION_COLOURS[1]],
    ["a_r", regions.a_r, GLOSSARY.radii.a_r, REGION_COLOURS[1]],
    ["a_t", regions.a_t, GLOSSARY.radii.a_t, REGION_COLOURS[2]],
  ];
  return (
    <dl class="radii" data-testid="radii">
      {rows.map(([k, v, what, c]) => (
        <div key={k}>
          <dt>
            <span class="swatch" style={{ background: c }} /> {k}
          </dt>
          <dd data-testid={`radius-${k}`}>{cm(v, 2)}</dd>
          <dd class="muted">{what}</dd>
        </div>
      ))}
    </dl>
  );
}

export function BandLegend() {
  const items: [string, string][] = [
    [REGION_BANDS.hdr, "0 to a_h: free band (H-DR), no robot force"],
    [REGION_BANDS.rdr, "a_h to a_r: restoring band (R-DR), the robot pulls back"],
    [REGION_BANDS.ssr, "a_r to a_t: transition to the safety stop (TS-SR)"],
    [BEYOND_A_T, "beyond a_t: safety stop (SS-SR), the robot holds still"],
  ];
  return (
    <p class="legend-regions">
      {items.map(([c, t]) => (
        <span key={t}>
          <span class="swatch" style={{ background: c, border: "1px solid #9ca3af" }} /> {t}
        </span>
      ))}
    </p>
  );
}

export function AhControl({ patient, onSaved }: { patient: Patient; onSaved: (p: Patient, note: string) => void }) {
  // The value in force (m): the saved answer until the page has reloaded the patient.
  const [saved, setSaved] = useState<number | null>(null);
  useEffect(() => setSaved(null), [patient]);
  const current = saved ?? patient.effective.radii.a_h;
  const inForce = cmAh(current);
  const fieldOf = (m: number) => (Math.round(m * 1000) / 10).toFixed(1);
  const [text, setText] = useState(fieldOf(current));
  // A new value in force (saved here, approved, another stage) resets the control to it.
  useEffect(() => setText(fieldOf(current)), [current]);
  const parsed = parseAhCm(text);
  const valid = parsed.tenths !== null;
  // What is previewed, shown on the button and sent: the entry rounded to 0.1 cm (m).
  const valueCm = parsed.tenths ?? Math.round(current * 1000) / 10;
  const a_h = Math.round(valueCm * 10) / 1000;
  const rounded = valid && parsed.value !== parsed.tenths;
  const [reason, setReason] = useState("");
  const [error, setError] = useState<unknown>(null);
  const [busy, setBusy] = useState(false);
  const params = patient.effective.params as Record<string, unknown>;
  const { regions, error: regionError } = useRegions(params, a_h);
  const changed = valid && Math.abs(a_h - current) > 5e-6;

  const save = async (e: Event) => {
    e.preventDefault();
    if (!changed) return;
    if (!reason.trim()) return setError(new Error("Say why you change a_h: the reason is kept in the audit trail."));
    setBusy(true);
    setError(null);
    try {
      const r = data(await api.PATCH("/api/patients/{patient_id}", { params: { path: { patient_id: patient.id } }, body: { a_h, reason: reason.trim() } }));
      const live = r.live_config;
      setReason("");
      setSaved(r.effective.radii.a_h);
      onSaved(r, live.sent ? `Saved; the running session's rig ${live.accepted ? "accepted" : "did not accept"} the change (${live.reason}).` : `Saved (${live.reason}).`);
    } catch (err) {
      setError(err);
    } finally {
      setBusy(false);
    }
  };

  return (
    <section class="card" aria-labelledby="ah-title">
      <h2 id="ah-title">Free band a_h</h2>
      <p class="muted">
        In force now: <strong data-testid="ah-in-force">{inForce}</strong> ({patient.effective.source.a_h === "patient" ? "the patient's own value" : `from stage ${patient.stage_code}`}). Move the control to see the bands before saving.
      </p>
      <form onSubmit={save} class="ah-form">
        <div class="ah-inputs">
          <label class="grow">
            a_h (cm)
            <AhSlider valueCm={valueCm} onCm={setText} testId="ah-slider" />
          </label>
          <label>
            value (cm)
            <input
              type="text"
              inputMode="decimal"
              value={text}
              onInput={(e) => setText(e.currentTarget.value)}
              aria-invalid={!valid}
              aria-describedby="ah-error"
              data-testid="ah-number"
            />
          </label>
        </div>
        {!valid && (
          <p class="error" id="ah-error" role="alert" data-testid="ah-error" ref={inView}>
            {parsed.error} Nothing is saved.
          </p>
        )}
        <p class="muted">Allowed: 0 to {A_H_MAX_CM} cm, in steps of 0.1 cm (the slider gives 0 to 5 cm three quarters of its track; type any value).</p>
        {rounded && (
          <p class="muted" data-testid="ah-rounded">
            a_h is set to the nearest 0.1 cm: {text.trim()} cm is previewed and saved as {valueCm.toFixed(1)} cm.
          </p>
        )}
        {valid && valueCm === 0 && <p class="muted">0 cm: no free band, the robot pulls back at the smallest deviation from the path.</p>}
        <ErrorBox error={regionError} />
        {regions && valid && (
          <div class="ah-preview">
            <Radii regions={regions} />
            <StiffnessChart regions={regions} />
            <BandLegend />
          </div>
        )}
        <label>
          Reason for the change (required, kept in the audit trail)
          <input value={reason} onInput={(e) => setReason(e.currentTarget.value)} placeholder="e.g. more control in the last sessions" data-testid="ah-reason" />
        </label>
        <ErrorBox error={error} />
        <div class="row">
          <button type="submit" disabled={busy || !changed} data-testid="ah-save">
            {!valid ? "Save (enter a valid a_h first)" : changed ? `Save a_h = ${valueCm.toFixed(1)} cm` : `Save (a_h is already ${inForce})`}
          </button>
          {(changed || !valid) && (
            <button type="button" class="secondary" onClick={() => setText(fieldOf(current))}>
              Back to {inForce}
            </button>
          )}
        </div>
      </form>
    </section>
  );
}

import { describe, expect, it } from "vitest";
import { A_H_MAX_CM, REGION_BANDS, cmAh, parseAhCm, regionColour, regionName, stiffness, translucent } from "./regions";

describe("parseAhCm", () => {
  it("reads centimetres, a decimal comma, and rounds half up to 0.1 cm", () => {
    expect(parseAhCm("2")).toEqual({ value: 2, tenths: 2, error: "" });
    expect(parseAhCm(" 2,55 ")).toEqual({ value: 2.55, tenths: 2.6, error: "" }); // 2.55·10 is 25.499… in binary
    expect(parseAhCm("30.04")).toEqual({ value: 30.04, tenths: 30, error: "" }); // set as 30.0: allowed
  });
  it("refuses what is not a number of centimetres in range, in words", () => {
    expect(parseAhCm("").error).toBe("Enter a_h in centimetres (a number from 0 to 30).");
    expect(parseAhCm("abc").error).toMatch(/^"abc" is not a number/);
    expect(parseAhCm("30.05").error).toBe("a_h must be from 0 to 30 cm; 30.05 cm is out of range.");
    expect(parseAhCm("-1").tenths).toBeNull();
  });
  it("takes its limit from the law's bound (0.3 m)", () => {
    expect(A_H_MAX_CM).toBe(30);
  });
});

describe("regions", () => {
  it("names and colours each telemetry code, idle otherwise", () => {
    expect([0, 1, 2, 3].map(regionName)).toEqual(["H-DR", "R-DR", "TS-SR", "SS-SR"]);
    expect(regionName(4)).toBe("idle");
    expect(regionColour(3)).toBe("#8f1d22");
    expect(regionColour(null)).toBe("#6b7280");
  });
  it("fills bands with the regions' hues, translucent", () => {
    expect(translucent("#2e9d5b", 0.16)).toBe("rgba(46,157,91,0.16)");
    expect(REGION_BANDS.ssr).toBe("rgba(209,52,59,0.14)");
  });
  it("k_p is 0 in H-DR and peaks at k1·4/27 where v = 1/3", () => {
    const a = 1000;
    const a_h = 0.02;
    expect(stiffness(0.015, a_h, a, 3000)).toBe(0);
    const peak = Math.sqrt(a_h * a_h + Math.log(3) / a); // v = exp(-a (r² − a_h²)) = 1/3
    expect(stiffness(peak, a_h, a, 3000)).toBeCloseTo((3000 * 4) / 27, 9);
    expect(stiffness(peak * 1.1, a_h, a, 3000)).toBeLessThan((3000 * 4) / 27);
  });
  it("writes a_h with one decimal, two when it is not a whole millimetre", () => {
    expect(cmAh(0.02)).toBe("2.0 cm");
    expect(cmAh(0.0255)).toBe("2.55 cm");
  });
});

"""The VLM prompt of the VGGT-Omega paper (supplement, "VLM Prompt"), verbatim, and the answer schema.

``PROMPT`` is the paper's text with the LaTeX markup rendered as plain text (``\\_`` -> ``_``,
``$^{\\circ}$`` -> ``°``, ``$>$90$\\%$`` -> ``>90%``, TeX quotes -> ASCII quotes); wording, order,
numbering and quotation marks are the paper's. :func:`parse_answer` validates a model's reply against
the schema and never guesses: anything else raises :class:`InvalidAnswer` carrying the raw text.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Literal

from stages.base import StageError

CLASSIFICATIONS = ("ACCEPT", "REJECT_HARD", "REJECT_SOFT")
DYNAMICS = ("Static", "Dynamic")

PROMPT = """\
"You are an expert in computer vision, photogrammetry, and Multi-View Geometry (MVG)."
"Analyze the video clip to determine if it is suitable for high-quality 3D reconstruction."
"You must categorize the video and extract scene metadata based on the strict criteria below."

STEP 1: CHECK FOR HARD REJECTION FACTORS
"Assess the following. If ANY are present, the Classification is 'REJECT_HARD'":
1. Discontinuities & Editing: Does the video contain cuts, dissolves, wipes, fades, or montage editing? (Must be a single continuous shot).
2. Non-Physical/2D Content: Is this a screen recording, a slideshow of static images, animation, or a cartoon? (Must be real-world footage).
3. Extreme Visual Failure: Severe motion blur (edges lost), severe rolling shutter (wobble/jello effect), or corruption/glitching.
4. Major Obstructions: Are there heavy overlays (large text/UI), watermarks, or physical obstructions like a finger covering the lens?
5. Non-Pinhole Projections: Is the footage 360° equirectangular or heavily distorted fisheye without calibration?

STEP 2: CHECK FOR GEOMETRIC & TEXTURAL SUITABILITY
"If the video passes Step 1, assess for reconstruction quality. If ANY are present, the Classification is 'REJECT_SOFT':"
1. Insufficient Parallax: Is the camera stationary? Does it only rotate (pan/tilt) or zoom without physical translation? (Translation is required for depth).
2. Texture Issues: Does the scene lack non-repetitive texture? (e.g., blank white walls, clear blue sky only, dark shadows, or highly repetitive patterns like grid tiles).
3. Specularities & Transparencies: Are the dominant features reflective (mirrors, water, glass) or transparent? (These create 'ghost' geometry).
4. Focus & DOF Issues: Is there severe focus hunting (pulsing), or is the depth-of-field so shallow that the background is entirely blurred (bokeh)?
5. Dynamic Dominance: Is the frame dominated (>90%) by a moving subject (e.g., a close-up talking head) while the static background is visible but minimal?

STEP 3: EXTRACT METADATA
"Determine the scene dynamics:"
1. Dynamic: Moving objects are present (people walking, cars moving, wind blowing trees heavily).
2. Static: The scene is rigid; only the camera is moving.

OUTPUT INSTRUCTIONS:
"Return a JSON object strictly following this schema. Do not output markdown formatting or explanations outside the JSON."
{
"classification":
"ACCEPT" | "REJECT_HARD" | "REJECT_SOFT",
"reason": "Brief descriptions of the primary
flaw or 'Good candidate'",
"scene_dynamics": "Static" | "Dynamic"
}

"Label Definitions:"
REJECT_HARD: Unusable due to editing, synthetic content, severe artifacts, or obstructions.
REJECT_SOFT: Technically usable but risks failure due to rotation-only, reflections, lack of texture, or focus issues.
ACCEPT: High-quality candidate. Single shot, clear translation/parallax, good texture, rigid geometry.
"""

#: JSON schema of the answer (for servers that support structured output, and for documentation).
ANSWER_SCHEMA = {
    "type": "object",
    "properties": {
        "classification": {"type": "string", "enum": list(CLASSIFICATIONS)},
        "reason": {"type": "string"},
        "scene_dynamics": {"type": "string", "enum": list(DYNAMICS)},
    },
    "required": ["classification", "reason", "scene_dynamics"],
}

_FENCE = re.compile(r"^\s*```(?:json)?\s*(.*?)\s*```\s*$", re.DOTALL)


class InvalidAnswer(StageError):
    """The model's reply is not a JSON object of the schema; ``raw`` keeps the reply as received."""

    code = "invalid_answer"

    def __init__(self, problem: str, raw: str, max_chars: int = 300) -> None:
        shown = raw if len(raw) <= max_chars else raw[:max_chars] + f"... [{len(raw)} chars]"
        super().__init__(f"{problem}; raw answer: {shown!r}")
        self.problem = problem
        self.raw = raw

    def __reduce__(self):  # keep both arguments through pickling (process pools)
        return (type(self), (self.problem, self.raw))


@dataclass(frozen=True)
class Verdict:
    """A validated answer: the paper's three keys."""

    classification: Literal["ACCEPT", "REJECT_HARD", "REJECT_SOFT"]
    reason: str
    scene_dynamics: Literal["Static", "Dynamic"]


def parse_answer(raw: str) -> Verdict:
    """Validate ``raw`` (the model's text) against :data:`ANSWER_SCHEMA`.

    A single surrounding markdown code fence is tolerated (the prompt forbids it, models add it); no
    other repair is attempted. Extra keys are ignored.

    Raises:
        InvalidAnswer: not JSON, not an object, a key missing, or a value outside its enum.
    """
    text = raw.strip()
    m = _FENCE.match(text)
    if m:
        text = m.group(1)
    try:
        obj = json.loads(text)
    except (json.JSONDecodeError, ValueError) as exc:
        raise InvalidAnswer(f"answer is not JSON ({exc.msg})", raw) from None
    if not isinstance(obj, dict):
        raise InvalidAnswer(f"answer is a JSON {type(obj).__name__}, not an object", raw)
    missing = [k for k in ANSWER_SCHEMA["required"] if k not in obj]
    if missing:
        raise InvalidAnswer(f"answer lacks key(s) {missing}", raw)
    cls, reason, dyn = obj["classification"], obj["reason"], obj["scene_dynamics"]
    if cls not in CLASSIFICATIONS:
        raise InvalidAnswer(f"classification {cls!r} is not one of {list(CLASSIFICATIONS)}", raw)
    if dyn not in DYNAMICS:
        raise InvalidAnswer(f"scene_dynamics {dyn!r} is not one of {list(DYNAMICS)}", raw)
    if not isinstance(reason, str):
        raise InvalidAnswer("reason is not a string", raw)
    return Verdict(cls, reason, dyn)


def answer_json(verdict: Verdict) -> str:
    """The canonical JSON of a verdict (what a well-behaved model returns)."""
    return json.dumps(
        {"classification": verdict.classification, "reason": verdict.reason, "scene_dynamics": verdict.scene_dynamics}
    )

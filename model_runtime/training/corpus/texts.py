# SPDX-License-Identifier: GPL-3.0-or-later
"""Sentences for the synthetic speech, written for this project and dedicated to the public
domain (CC0), plus the transcripts of the real clips in ../shared/data/speech.

They mix calm narration, explanation, questions, excitement and sadness so that espeak's
intonation (it follows punctuation) and the chosen rate and pitch range give speech of
different arousal.
"""

from __future__ import annotations

import json
from pathlib import Path

CALM = (
    "Let me tell you how this works, one step at a time.",
    "The river runs quietly past the old mill, and nobody hurries here.",
    "We usually meet on Tuesday mornings to plan the week ahead.",
    "First you open the box, then you take out the small blue part.",
    "It was a long day, so I went home early and made some tea.",
    "The library closes at six, but the reading room stays open a little longer.",
    "Most of the time the answer is simpler than we expect.",
    "She walked along the beach and watched the boats come in.",
    "There are three things I would like to talk about today.",
    "In the morning the village is covered in a thin grey fog.",
    "You can find the results on the second page of the report.",
    "The garden needs water twice a week during the summer.",
    "My grandfather kept every letter he ever received.",
    "We tried a different approach, and it worked rather well.",
    "The train leaves from platform four at twenty past nine.",
    "Put the plates on the left and the cups on the right.",
    "This map shows the roads, the rivers and the small towns in between.",
    "He spoke slowly, as if every word had to be weighed.",
    "At the end of the street there is a bakery that opens before dawn.",
    "The idea is to keep things small and easy to repair.",
    "When the rain stopped, the children went back outside to play.",
    "I think we should wait until everyone has arrived.",
    "The museum has a room full of old clocks that still tick.",
    "Write your name at the top of the page, please.",
    "A good teacher listens more than she talks.",
    "The mountain path is steep, but the view from the top is worth it.",
    "We planted apple trees along the fence ten years ago.",
    "Every evening the lighthouse sends its beam across the bay.",
    "Please turn to the next slide, where the numbers are shown in a table.",
    "The cat sleeps on the windowsill whenever the sun comes out.",
)
EXCITED = (
    "This is absolutely amazing, I cannot believe we actually did it!",
    "Look over there, the whole sky is full of fireworks!",
    "We won the match in the very last minute!",
    "Come on, everybody, hurry up, the show is about to start!",
    "Yes, yes, that is exactly what I have been trying to say!",
    "Wow, you really built all of this by yourself?",
    "Stop right there, do not touch that button!",
    "The crowd went wild when the band came back on stage!",
    "I got the job, they called me this morning!",
    "Quick, grab your coat, we are going to miss the bus!",
    "That was the best concert I have ever been to!",
    "Hey, over here, I saved you a seat!",
    "Can you imagine, a whole week at the seaside!",
    "No way, that is the biggest fish I have ever seen!",
    "Happy birthday, we have a huge surprise for you!",
    "Listen, this part is important, so pay attention!",
    "Go, go, go, you are almost at the finish line!",
    "Incredible, the rocket is lifting off right now!",
    "I am so proud of every single one of you!",
    "Watch out, the ball is coming straight at you!",
    "We did it, the bridge is finally open!",
    "Hurry, the doors close in one minute!",
    "What a fantastic idea, let us try it right away!",
    "Everyone, raise your hands if you can hear me!",
    "Welcome, welcome, it is so wonderful to see you all!",
)
QUESTIONS = (
    "Have you ever wondered why the sea is salty?",
    "What would you do if you had a whole day free?",
    "Could you tell me the way to the station, please?",
    "Do you remember the first book you ever read?",
    "Why does the bread always fall on the buttered side?",
    "Is this the right moment to make a decision?",
    "How many people do you think live in this city?",
    "Where did you put the keys after we came home?",
    "Would you rather travel by train or by plane?",
    "Who taught you to ride a bicycle?",
    "Shall we start with the easy questions or the hard ones?",
    "What happens if we simply try it and see?",
    "Did anyone notice the light flickering last night?",
    "Can we do better than this, and if so, how?",
    "When was the last time you looked at the stars?",
)
SAD = (
    "I am sorry, but the shop has closed for good.",
    "He waited at the station, but she never came.",
    "The old house was sold, and the garden is gone now.",
    "It has been a difficult year for all of us.",
    "We lost the game, and nobody said a word on the way home.",
    "The letter arrived too late to change anything.",
    "She looked out of the window and sighed.",
    "I miss the long summer evenings we used to have.",
    "There was nothing left to do but wait.",
    "The rain kept falling, and the streets were empty.",
    "I tried my best, but it was not enough this time.",
    "Nobody remembers the name of the little theatre any more.",
    "We said goodbye at the gate and did not look back.",
    "The dog is getting old and sleeps most of the day.",
    "I do not know what to say, I am simply very tired.",
)
EXPLAIN = (
    "On the one hand the plan is cheap, on the other hand it takes a lot of time.",
    "If you double the size of the box, you need eight times as much paper.",
    "The first group grew faster, while the second group barely changed.",
    "Think of it as a bridge between two islands.",
    "Imagine a line that goes up, and then suddenly drops down again.",
    "There are big differences between the north and the south.",
    "We can either go around the hill or straight through the forest.",
    "The more you practise, the easier it becomes.",
    "Here is the problem, and here, right next to it, is the solution.",
    "Some of these ideas are old, but a few of them are completely new.",
    "It goes from very small, to medium, to really enormous.",
    "You push this side down, and the other side comes up.",
    "Numbers went up in spring, stayed flat in summer and fell in the autumn.",
    "Let us compare the two pictures, this one and that one.",
    "Everything starts here in the centre and spreads out in all directions.",
    "Not only is it faster, it is also much safer.",
    "Put simply, we need more people and less paperwork.",
    "The first step is to listen, the second is to ask good questions.",
    "Half of the money goes to the school and the other half to the hospital.",
    "Keep your hands open, palms up, and move them slowly apart.",
    "Small changes, made every day, add up to something big.",
    "The story begins in a tiny village far away in the mountains.",
    "Picture a circle, then draw a square around it.",
    "From the beginning to the end, the whole journey took four hours.",
    "On Monday it was sunny, on Tuesday it rained, and on Wednesday it snowed.",
)
ALL_STYLES = {"calm": CALM, "excited": EXCITED, "question": QUESTIONS, "sad": SAD,
              "explain": EXPLAIN}
# How each kind of sentence tends to be said: espeak settings are drawn around this arousal.
STYLE_AROUSAL = {"calm": 0.3, "excited": 0.85, "question": 0.55, "sad": 0.15, "explain": 0.5}


def real_transcripts(speech_dir) -> list[str]:
    """The transcripts of the real clips (public domain), to reuse as TTS text."""
    manifest = Path(speech_dir) / "manifest.json"
    if not manifest.is_file():
        return []
    try:
        clips = json.loads(manifest.read_text(encoding="utf-8")).get("clips", [])
    except (OSError, json.JSONDecodeError, AttributeError):
        return []
    return [str(c.get("transcript_raw") or c.get("transcript") or "") for c in clips
            if isinstance(c, dict) and (c.get("transcript_raw") or c.get("transcript"))]

# SPDX-License-Identifier: GPL-3.0-or-later
"""Bone detection on real rig naming, mapping checks, mirroring and presets (no bpy).

Each rig is written out as "bone<parent" words (an empty parent is a root), taken from the
rigs themselves: the Rigify lists come from Blender 5.0.1's human metarig and the rig Rigify
generates from it (upper body; legs, fingers and face left out).
"""

import json

import pytest

from model_runtime import bone_map
from model_runtime.bone_map import SLOTS, detect, parse_name
from model_runtime.errors import S2AGInputError


def rig(text: str) -> dict:
    """'child<parent child<parent ...' -> {child: parent or None}."""
    out = {}
    for word in text.split():
        child, _, parent = word.partition("<")
        out[child.replace("~", " ")] = parent.replace("~", " ") or None
    return out


def expect(spine, neck, head, cl, ul, fl, cr, ur, fr) -> dict:
    return dict(zip(SLOTS, (spine, neck, head, cl, ul, fl, cr, ur, fr)))


RIGIFY_METARIG = rig("""
    spine< spine.001<spine spine.002<spine.001 spine.003<spine.002 spine.004<spine.003
    spine.005<spine.004 spine.006<spine.005 face<spine.006 nose<face shoulder.L<spine.003
    upper_arm.L<shoulder.L forearm.L<upper_arm.L hand.L<forearm.L palm.01.L<hand.L
    f_index.01.L<palm.01.L shoulder.R<spine.003 upper_arm.R<shoulder.R forearm.R<upper_arm.R
    hand.R<forearm.R breast.L<spine.003 breast.R<spine.003 pelvis.L<spine pelvis.R<spine
    thigh.L<spine shin.L<thigh.L thigh.R<spine shin.R<thigh.R
""")

RIGIFY_GENERATED = rig("""
    root< DEF-spine<root DEF-spine.001<DEF-spine DEF-spine.002<DEF-spine.001
    DEF-spine.003<DEF-spine.002 DEF-spine.004<DEF-spine.003 DEF-spine.005<DEF-spine.004
    DEF-spine.006<DEF-spine.005 VIS_upper_arm_ik_pole.L<root VIS_upper_arm_ik_pole.R<root
    MCH-torso.parent< torso<MCH-torso.parent hips<torso chest<torso MCH-spine.001<torso
    spine_fk.001<MCH-spine.001 MCH-spine<spine_fk.001 spine_fk<MCH-spine tweak_spine<spine_fk
    ORG-spine<tweak_spine ORG-pelvis.L<ORG-spine DEF-pelvis.L<ORG-pelvis.L
    ORG-pelvis.R<ORG-spine DEF-pelvis.R<ORG-pelvis.R tweak_spine.001<spine_fk
    ORG-spine.001<tweak_spine.001 MCH-WGT-hips<spine_fk MCH-spine.002<torso
    spine_fk.002<MCH-spine.002 MCH-pivot<spine_fk.002 tweak_spine.002<MCH-pivot
    ORG-spine.002<tweak_spine.002 MCH-spine.003<spine_fk.002 spine_fk.003<MCH-spine.003
    ORG-spine.004<spine_fk.003 ORG-spine.005<ORG-spine.004 ORG-spine.006<ORG-spine.005
    MCH-ROT-neck<spine_fk.003 neck<MCH-ROT-neck MCH-ROT-head<neck head<MCH-ROT-head
    tweak_spine.004<neck MCH-STR-neck<neck MCH-spine.005<MCH-STR-neck
    tweak_spine.005<MCH-spine.005 tweak_spine.003<spine_fk.003 ORG-spine.003<tweak_spine.003
    ORG-shoulder.L<ORG-spine.003 ORG-upper_arm.L<ORG-shoulder.L ORG-forearm.L<ORG-upper_arm.L
    ORG-hand.L<ORG-forearm.L MCH-hand_tweak.L<ORG-hand.L hand_tweak.L<MCH-hand_tweak.L
    MCH-forearm_tweak.L<ORG-forearm.L forearm_tweak.L<MCH-forearm_tweak.L
    MCH-forearm_tweak.L.001<ORG-forearm.L forearm_tweak.L.001<MCH-forearm_tweak.L.001
    MCH-upper_arm_parent_widget.L<ORG-upper_arm.L MCH-upper_arm_tweak.L.001<ORG-upper_arm.L
    upper_arm_tweak.L.001<MCH-upper_arm_tweak.L.001 DEF-shoulder.L<ORG-shoulder.L
    upper_arm_parent.L<ORG-shoulder.L MCH-upper_arm_parent.L<ORG-shoulder.L
    upper_arm_fk.L<MCH-upper_arm_parent.L forearm_fk.L<upper_arm_fk.L
    MCH-hand_fk.L<forearm_fk.L hand_fk.L<MCH-hand_fk.L
    MCH-upper_arm_ik_swing.L<MCH-upper_arm_parent.L upper_arm_ik.L<MCH-upper_arm_ik_swing.L
    MCH-forearm_ik.L<upper_arm_ik.L MCH-upper_arm_tweak.L<ORG-shoulder.L
    upper_arm_tweak.L<MCH-upper_arm_tweak.L DEF-upper_arm.L<ORG-shoulder.L
    DEF-upper_arm.L.001<DEF-upper_arm.L DEF-forearm.L<DEF-upper_arm.L.001
    DEF-forearm.L.001<DEF-forearm.L DEF-hand.L<DEF-forearm.L.001 ORG-shoulder.R<ORG-spine.003
    ORG-upper_arm.R<ORG-shoulder.R ORG-forearm.R<ORG-upper_arm.R ORG-hand.R<ORG-forearm.R
    MCH-hand_tweak.R<ORG-hand.R hand_tweak.R<MCH-hand_tweak.R MCH-forearm_tweak.R<ORG-forearm.R
    forearm_tweak.R<MCH-forearm_tweak.R MCH-forearm_tweak.R.001<ORG-forearm.R
    forearm_tweak.R.001<MCH-forearm_tweak.R.001 MCH-upper_arm_parent_widget.R<ORG-upper_arm.R
    MCH-upper_arm_tweak.R.001<ORG-upper_arm.R upper_arm_tweak.R.001<MCH-upper_arm_tweak.R.001
    DEF-shoulder.R<ORG-shoulder.R upper_arm_parent.R<ORG-shoulder.R
    MCH-upper_arm_parent.R<ORG-shoulder.R upper_arm_fk.R<MCH-upper_arm_parent.R
    forearm_fk.R<upper_arm_fk.R MCH-hand_fk.R<forearm_fk.R hand_fk.R<MCH-hand_fk.R
    MCH-upper_arm_ik_swing.R<MCH-upper_arm_parent.R upper_arm_ik.R<MCH-upper_arm_ik_swing.R
    MCH-forearm_ik.R<upper_arm_ik.R MCH-upper_arm_tweak.R<ORG-shoulder.R
    upper_arm_tweak.R<MCH-upper_arm_tweak.R DEF-upper_arm.R<ORG-shoulder.R
    DEF-upper_arm.R.001<DEF-upper_arm.R DEF-forearm.R<DEF-upper_arm.R.001
    DEF-forearm.R.001<DEF-forearm.R DEF-hand.R<DEF-forearm.R.001 ORG-breast.L<ORG-spine.003
    DEF-breast.L<ORG-breast.L ORG-breast.R<ORG-spine.003 DEF-breast.R<ORG-breast.R
    breast.L<ORG-spine.003 breast.R<ORG-spine.003 shoulder.L<ORG-spine.003
    shoulder.R<ORG-spine.003 MCH-WGT-chest<spine_fk.003 MCH-hand_ik.parent.L<
    hand_ik.L<MCH-hand_ik.parent.L MCH-upper_arm_ik_target.L<hand_ik.L
    MCH-upper_arm_ik_target.parent.L< upper_arm_ik_target.L<MCH-upper_arm_ik_target.parent.L
    MCH-hand_ik.parent.R< hand_ik.R<MCH-hand_ik.parent.R MCH-upper_arm_ik_target.R<hand_ik.R
    MCH-upper_arm_ik_target.parent.R< upper_arm_ik_target.R<MCH-upper_arm_ik_target.parent.R
""")

RIGIFY_DEF_ONLY = rig("""
    root< DEF-spine<root DEF-spine.001<DEF-spine DEF-spine.002<DEF-spine.001
    DEF-spine.003<DEF-spine.002 DEF-spine.004<DEF-spine.003 DEF-spine.005<DEF-spine.004
    DEF-spine.006<DEF-spine.005 DEF-shoulder.L<DEF-spine.003 DEF-upper_arm.L<DEF-shoulder.L
    DEF-upper_arm.L.001<DEF-upper_arm.L DEF-forearm.L<DEF-upper_arm.L.001
    DEF-forearm.L.001<DEF-forearm.L DEF-hand.L<DEF-forearm.L.001 DEF-shoulder.R<DEF-spine.003
    DEF-upper_arm.R<DEF-shoulder.R DEF-upper_arm.R.001<DEF-upper_arm.R
    DEF-forearm.R<DEF-upper_arm.R.001 DEF-forearm.R.001<DEF-forearm.R DEF-hand.R<DEF-forearm.R.001
    DEF-breast.L<DEF-spine.003 DEF-breast.R<DEF-spine.003 DEF-thigh.L<DEF-spine
""")

MIXAMO = rig("""
    mixamorig:Hips< mixamorig:Spine<mixamorig:Hips mixamorig:Spine1<mixamorig:Spine
    mixamorig:Spine2<mixamorig:Spine1 mixamorig:Neck<mixamorig:Spine2
    mixamorig:Head<mixamorig:Neck mixamorig:HeadTop_End<mixamorig:Head
    mixamorig:LeftEye<mixamorig:Head mixamorig:RightEye<mixamorig:Head
    mixamorig:LeftShoulder<mixamorig:Spine2 mixamorig:LeftArm<mixamorig:LeftShoulder
    mixamorig:LeftForeArm<mixamorig:LeftArm mixamorig:LeftHand<mixamorig:LeftForeArm
    mixamorig:LeftHandThumb1<mixamorig:LeftHand mixamorig:LeftHandIndex1<mixamorig:LeftHand
    mixamorig:RightShoulder<mixamorig:Spine2 mixamorig:RightArm<mixamorig:RightShoulder
    mixamorig:RightForeArm<mixamorig:RightArm mixamorig:RightHand<mixamorig:RightForeArm
    mixamorig:LeftUpLeg<mixamorig:Hips mixamorig:LeftLeg<mixamorig:LeftUpLeg
    mixamorig:LeftFoot<mixamorig:LeftLeg mixamorig:LeftToeBase<mixamorig:LeftFoot
    mixamorig:RightUpLeg<mixamorig:Hips
""")

UE4 = rig("""
    root< pelvis<root spine_01<pelvis spine_02<spine_01 spine_03<spine_02 clavicle_l<spine_03
    upperarm_l<clavicle_l lowerarm_l<upperarm_l hand_l<lowerarm_l index_01_l<hand_l
    lowerarm_twist_01_l<lowerarm_l upperarm_twist_01_l<upperarm_l clavicle_r<spine_03
    upperarm_r<clavicle_r lowerarm_r<upperarm_r hand_r<lowerarm_r lowerarm_twist_01_r<lowerarm_r
    upperarm_twist_01_r<upperarm_r neck_01<spine_03 head<neck_01 thigh_l<pelvis calf_l<thigh_l
    thigh_r<pelvis ik_foot_root<root ik_foot_l<ik_foot_root ik_hand_root<root
    ik_hand_gun<ik_hand_root ik_hand_l<ik_hand_gun ik_hand_r<ik_hand_gun
""")

UE5 = rig("""
    root< pelvis<root spine_01<pelvis spine_02<spine_01 spine_03<spine_02 spine_04<spine_03
    spine_05<spine_04 spine_04_latissimus_l<spine_04 neck_01<spine_05 neck_02<neck_01
    head<neck_02 clavicle_l<spine_05 clavicle_out_l<clavicle_l clavicle_scap_l<clavicle_l
    clavicle_pec_l<spine_05 upperarm_l<clavicle_l upperarm_twist_01_l<upperarm_l
    upperarm_twist_02_l<upperarm_l upperarm_correctiveRoot_l<upperarm_l
    upperarm_bck_l<upperarm_correctiveRoot_l upperarm_fwd_l<upperarm_correctiveRoot_l
    lowerarm_l<upperarm_l lowerarm_twist_01_l<lowerarm_l lowerarm_twist_02_l<lowerarm_l
    lowerarm_correctiveRoot_l<lowerarm_l lowerarm_in_l<lowerarm_correctiveRoot_l hand_l<lowerarm_l
    clavicle_r<spine_05 clavicle_pec_r<spine_05 upperarm_r<clavicle_r
    upperarm_twist_01_r<upperarm_r lowerarm_r<upperarm_r lowerarm_twist_01_r<lowerarm_r
    hand_r<lowerarm_r thigh_l<pelvis thigh_r<pelvis ik_hand_root<root ik_hand_gun<ik_hand_root
    ik_hand_l<ik_hand_gun
""")

MAKEHUMAN = rig("""
    root< spine05<root spine04<spine05 spine03<spine04 spine02<spine03 spine01<spine02
    neck01<spine01 neck02<neck01 neck03<neck02 head<neck03 jaw<head breast.L<spine02
    clavicle.L<spine01 shoulder01.L<clavicle.L upperarm01.L<shoulder01.L upperarm02.L<upperarm01.L
    lowerarm01.L<upperarm02.L lowerarm02.L<lowerarm01.L wrist.L<lowerarm02.L breast.R<spine02
    clavicle.R<spine01 shoulder01.R<clavicle.R upperarm01.R<shoulder01.R upperarm02.R<upperarm01.R
    lowerarm01.R<upperarm02.R lowerarm02.R<lowerarm01.R wrist.R<lowerarm02.R pelvis.L<root
    upperleg01.L<pelvis.L pelvis.R<root upperleg01.R<pelvis.R
""")

VRM = rig("""
    Root< J_Bip_C_Hips<Root J_Bip_C_Spine<J_Bip_C_Hips J_Bip_C_Chest<J_Bip_C_Spine
    J_Bip_C_UpperChest<J_Bip_C_Chest J_Bip_C_Neck<J_Bip_C_UpperChest J_Bip_C_Head<J_Bip_C_Neck
    J_Adj_L_FaceEye<J_Bip_C_Head J_Sec_L_Bust1<J_Bip_C_UpperChest J_Sec_L_Bust2<J_Sec_L_Bust1
    J_Bip_L_Shoulder<J_Bip_C_UpperChest J_Bip_L_UpperArm<J_Bip_L_Shoulder
    J_Bip_L_LowerArm<J_Bip_L_UpperArm J_Bip_L_Hand<J_Bip_L_LowerArm
    J_Sec_L_TopsUpperArmInside<J_Bip_L_UpperArm J_Bip_R_Shoulder<J_Bip_C_UpperChest
    J_Bip_R_UpperArm<J_Bip_R_Shoulder J_Bip_R_LowerArm<J_Bip_R_UpperArm
    J_Bip_R_Hand<J_Bip_R_LowerArm J_Bip_L_UpperLeg<J_Bip_C_Hips J_Sec_Hair1_01<J_Bip_C_Head
""")

SMPLX = rig("""
    pelvis< left_hip<pelvis right_hip<pelvis spine1<pelvis left_knee<left_hip spine2<spine1
    spine3<spine2 neck<spine3 head<neck jaw<head left_eye_smplhf<head right_eye_smplhf<head
    left_collar<spine3 left_shoulder<left_collar left_elbow<left_shoulder left_wrist<left_elbow
    left_index1<left_wrist right_collar<spine3 right_shoulder<right_collar
    right_elbow<right_shoulder right_wrist<right_elbow
""")

SMPL_FBX = rig("""
    m_avg_Pelvis< m_avg_L_Hip<m_avg_Pelvis m_avg_R_Hip<m_avg_Pelvis m_avg_Spine1<m_avg_Pelvis
    m_avg_Spine2<m_avg_Spine1 m_avg_Spine3<m_avg_Spine2 m_avg_Neck<m_avg_Spine3
    m_avg_Head<m_avg_Neck m_avg_L_Collar<m_avg_Spine3 m_avg_L_Shoulder<m_avg_L_Collar
    m_avg_L_Elbow<m_avg_L_Shoulder m_avg_L_Wrist<m_avg_L_Elbow m_avg_L_Hand<m_avg_L_Wrist
    m_avg_R_Collar<m_avg_Spine3 m_avg_R_Shoulder<m_avg_R_Collar m_avg_R_Elbow<m_avg_R_Shoulder
    m_avg_R_Wrist<m_avg_R_Elbow m_avg_R_Hand<m_avg_R_Wrist
""")

CHARACTER_CREATOR = rig("""
    CC_Base_BoneRoot< CC_Base_Hip<CC_Base_BoneRoot CC_Base_Pelvis<CC_Base_Hip
    CC_Base_L_Thigh<CC_Base_Pelvis CC_Base_Waist<CC_Base_Hip CC_Base_Spine01<CC_Base_Waist
    CC_Base_Spine02<CC_Base_Spine01 CC_Base_NeckTwist01<CC_Base_Spine02
    CC_Base_NeckTwist02<CC_Base_NeckTwist01 CC_Base_Head<CC_Base_NeckTwist02
    CC_Base_FacialBone<CC_Base_Head CC_Base_L_Breast<CC_Base_Spine02
    CC_Base_L_Clavicle<CC_Base_Spine02 CC_Base_L_Upperarm<CC_Base_L_Clavicle
    CC_Base_L_UpperarmTwist01<CC_Base_L_Upperarm CC_Base_L_UpperarmTwist02<CC_Base_L_Upperarm
    CC_Base_L_Forearm<CC_Base_L_Upperarm CC_Base_L_ForearmTwist01<CC_Base_L_Forearm
    CC_Base_L_ElbowShareBone<CC_Base_L_Forearm CC_Base_L_Hand<CC_Base_L_Forearm
    CC_Base_R_Clavicle<CC_Base_Spine02 CC_Base_R_Upperarm<CC_Base_R_Clavicle
    CC_Base_R_UpperarmTwist01<CC_Base_R_Upperarm CC_Base_R_Forearm<CC_Base_R_Upperarm
    CC_Base_R_Hand<CC_Base_R_Forearm
""")

DAZ_G8 = rig("""
    hip< pelvis<hip lThighBend<pelvis rThighBend<pelvis abdomenLower<hip
    abdomenUpper<abdomenLower chestLower<abdomenUpper chestUpper<chestLower lPectoral<chestUpper
    lCollar<chestUpper lShldrBend<lCollar lShldrTwist<lShldrBend lForearmBend<lShldrTwist
    lForearmTwist<lForearmBend lHand<lForearmTwist rCollar<chestUpper rShldrBend<rCollar
    rShldrTwist<rShldrBend rForearmBend<rShldrTwist rForearmTwist<rForearmBend
    rHand<rForearmTwist neckLower<chestUpper neckUpper<neckLower head<neckUpper lEye<head
""")

DAZ_G2 = rig("""
    hip< pelvis<hip abdomen<hip abdomen2<abdomen chest<abdomen2 neck<chest head<neck
    lCollar<chest lShldr<lCollar lForeArm<lShldr lHand<lForeArm rCollar<chest rShldr<rCollar
    rForeArm<rShldr rHand<rForeArm lThigh<pelvis
""")

BIPED = rig("""
    Bip01< Bip01~Pelvis<Bip01 Bip01~Spine<Bip01~Pelvis Bip01~Spine1<Bip01~Spine
    Bip01~Spine2<Bip01~Spine1 Bip01~Neck<Bip01~Spine2 Bip01~Head<Bip01~Neck
    Bip01~L~Clavicle<Bip01~Neck Bip01~L~UpperArm<Bip01~L~Clavicle
    Bip01~L~Forearm<Bip01~L~UpperArm Bip01~L~Hand<Bip01~L~Forearm
    Bip01~R~Clavicle<Bip01~Neck Bip01~R~UpperArm<Bip01~R~Clavicle
    Bip01~R~Forearm<Bip01~R~UpperArm Bip01~R~Hand<Bip01~R~Forearm Bip01~L~Thigh<Bip01~Pelvis
""")

GENERIC_DOT = rig("""
    Root< Hips<Root Spine<Hips Chest<Spine Neck<Chest Head<Neck Shoulder.L<Chest
    UpperArm.L<Shoulder.L ForeArm.L<UpperArm.L Hand.L<ForeArm.L Shoulder.R<Chest
    UpperArm.R<Shoulder.R ForeArm.R<UpperArm.R Hand.R<ForeArm.R Thigh.L<Hips
""")

GENERIC_UNDERSCORE = rig("""
    hips< spine<hips spine1<spine neck<spine1 head<neck Clavicle_L<spine1
    Arm_Upper_L<Clavicle_L Arm_Lower_L<Arm_Upper_L Hand_L<Arm_Lower_L Clavicle_R<spine1
    Arm_Upper_R<Clavicle_R Arm_Lower_R<Arm_Upper_R Hand_R<Arm_Lower_R
""")

GENERIC_LEFT_RIGHT = rig("""
    Hips< Spine<Hips Spine1<Spine Neck<Spine1 Head<Neck LeftCollar<Spine1
    LeftUpperArm<LeftCollar LeftLowerArm<LeftUpperArm LeftHand<LeftLowerArm
    RightCollar<Spine1 RightUpperArm<RightCollar RightLowerArm<RightUpperArm
""")


def _prefixed(base: dict, old: str, new: str) -> dict:
    ren = lambda n: None if n is None else n.replace(old, new)  # noqa: E731
    return {ren(c): ren(p) for c, p in base.items()}


CASES = {
    "rigify metarig": (RIGIFY_METARIG, expect(
        "spine.003", "spine.004", "spine.006", "shoulder.L", "upper_arm.L", "forearm.L",
        "shoulder.R", "upper_arm.R", "forearm.R")),
    # The generated rig: FK controls, never DEF-/ORG-/MCH-, IK or tweak bones.
    "rigify generated": (RIGIFY_GENERATED, expect(
        "spine_fk.003", "neck", "head", "shoulder.L", "upper_arm_fk.L", "forearm_fk.L",
        "shoulder.R", "upper_arm_fk.R", "forearm_fk.R")),
    "rigify DEF only": (RIGIFY_DEF_ONLY, expect(
        "DEF-spine.003", "DEF-spine.004", "DEF-spine.006", "DEF-shoulder.L", "DEF-upper_arm.L",
        "DEF-forearm.L", "DEF-shoulder.R", "DEF-upper_arm.R", "DEF-forearm.R")),
    "mixamo": (MIXAMO, expect(*("mixamorig:" + n for n in (
        "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "RightShoulder",
        "RightArm", "RightForeArm")))),
    "mixamo1": (_prefixed(MIXAMO, "mixamorig:", "mixamorig1:"), expect(*(
        "mixamorig1:" + n for n in ("Spine2", "Neck", "Head", "LeftShoulder", "LeftArm",
                                    "LeftForeArm", "RightShoulder", "RightArm", "RightForeArm")))),
    "mixamo underscore": (_prefixed(MIXAMO, "mixamorig:", "mixamorig_"), expect(*(
        "mixamorig_" + n for n in ("Spine2", "Neck", "Head", "LeftShoulder", "LeftArm",
                                   "LeftForeArm", "RightShoulder", "RightArm", "RightForeArm")))),
    "mixamo bare": (_prefixed(MIXAMO, "mixamorig:", ""), expect(
        "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "RightShoulder",
        "RightArm", "RightForeArm")),
    "ue4": (UE4, expect("spine_03", "neck_01", "head", "clavicle_l", "upperarm_l", "lowerarm_l",
                        "clavicle_r", "upperarm_r", "lowerarm_r")),
    "ue5": (UE5, expect("spine_05", "neck_01", "head", "clavicle_l", "upperarm_l", "lowerarm_l",
                        "clavicle_r", "upperarm_r", "lowerarm_r")),
    "makehuman": (MAKEHUMAN, expect(
        "spine01", "neck01", "head", "clavicle.L", "upperarm01.L", "lowerarm01.L", "clavicle.R",
        "upperarm01.R", "lowerarm01.R")),
    "vrm names": (VRM, expect(
        "J_Bip_C_UpperChest", "J_Bip_C_Neck", "J_Bip_C_Head", "J_Bip_L_Shoulder",
        "J_Bip_L_UpperArm", "J_Bip_L_LowerArm", "J_Bip_R_Shoulder", "J_Bip_R_UpperArm",
        "J_Bip_R_LowerArm")),
    # SMPL's trap: "shoulder" is the upper arm, "collar" the clavicle, "elbow" the forearm.
    "smpl-x": (SMPLX, expect("spine3", "neck", "head", "left_collar", "left_shoulder",
                             "left_elbow", "right_collar", "right_shoulder", "right_elbow")),
    "smpl fbx": (SMPL_FBX, expect(
        "m_avg_Spine3", "m_avg_Neck", "m_avg_Head", "m_avg_L_Collar", "m_avg_L_Shoulder",
        "m_avg_L_Elbow", "m_avg_R_Collar", "m_avg_R_Shoulder", "m_avg_R_Elbow")),
    "character creator": (CHARACTER_CREATOR, expect(
        "CC_Base_Spine02", "CC_Base_NeckTwist01", "CC_Base_Head", "CC_Base_L_Clavicle",
        "CC_Base_L_Upperarm", "CC_Base_L_Forearm", "CC_Base_R_Clavicle", "CC_Base_R_Upperarm",
        "CC_Base_R_Forearm")),
    # DAZ's trap: ShldrBend is the upper arm.
    "daz g8": (DAZ_G8, expect("chestUpper", "neckLower", "head", "lCollar", "lShldrBend",
                              "lForearmBend", "rCollar", "rShldrBend", "rForearmBend")),
    "daz g2": (DAZ_G2, expect("chest", "neck", "head", "lCollar", "lShldr", "lForeArm",
                              "rCollar", "rShldr", "rForeArm")),
    "3ds max biped": (BIPED, expect(
        "Bip01 Spine2", "Bip01 Neck", "Bip01 Head", "Bip01 L Clavicle", "Bip01 L UpperArm",
        "Bip01 L Forearm", "Bip01 R Clavicle", "Bip01 R UpperArm", "Bip01 R Forearm")),
    "generic .L/.R": (GENERIC_DOT, expect(
        "Chest", "Neck", "Head", "Shoulder.L", "UpperArm.L", "ForeArm.L", "Shoulder.R",
        "UpperArm.R", "ForeArm.R")),
    "generic _L/_R": (GENERIC_UNDERSCORE, expect(
        "spine1", "neck", "head", "Clavicle_L", "Arm_Upper_L", "Arm_Lower_L", "Clavicle_R",
        "Arm_Upper_R", "Arm_Lower_R")),
    "generic Left/Right": (GENERIC_LEFT_RIGHT, expect(
        "Spine1", "Neck", "Head", "LeftCollar", "LeftUpperArm", "LeftLowerArm", "RightCollar",
        "RightUpperArm", "RightLowerArm")),
}


@pytest.mark.parametrize("family", list(CASES))
def test_detects_every_family(family):
    parents, expected = CASES[family]
    assert detect(list(parents), parents) == expected


@pytest.mark.parametrize("family", ["mixamo", "ue4", "ue5", "makehuman", "daz g8", "smpl-x",
                                    "character creator", "rigify metarig", "vrm names"])
def test_detects_from_names_alone(family):
    parents, expected = CASES[family]
    assert detect(list(parents)) == expected


def test_rigify_generated_never_picks_helper_bones():
    found = detect(list(RIGIFY_GENERATED), RIGIFY_GENERATED)
    for bone in found.values():
        assert not bone.startswith(("MCH-", "ORG-", "DEF-", "tweak_", "VIS_")), bone
        assert "_ik" not in bone and "tweak" not in bone, bone


def test_rigify_generated_falls_back_to_def_then_org():
    no_controls = {n: p for n, p in RIGIFY_GENERATED.items()
                   if n.startswith(("DEF-", "ORG-", "MCH-")) or n == "root"}
    found = detect(list(no_controls), no_controls)
    assert found["upper_arm.L"] == "DEF-upper_arm.L"     # not the .001 twist segment
    assert found["spine"] == "DEF-spine.003" and found["head"] == "DEF-spine.006"
    only_org = {n: p for n, p in no_controls.items() if not n.startswith("DEF-")}
    assert detect(list(only_org), only_org)["forearm.R"] == "ORG-forearm.R"


def test_vrm_humanoid_map_wins_over_names():
    names = ["Hips", "Bone.001", "Bone.002", "Bone.003", "Bone.004", "Sh.L", "Ua.L", "La.L",
             "Sh.R", "Ua.R", "La.R"]
    humanoid = {"hips": "Hips", "spine": "Bone.001", "chest": "Bone.002", "neck": "Bone.003",
                "head": "Bone.004", "leftShoulder": "Sh.L", "leftUpperArm": "Ua.L",
                "leftLowerArm": "La.L", "rightShoulder": "Sh.R", "rightUpperArm": "Ua.R",
                "rightLowerArm": "La.R", "leftHand": "missing-bone"}
    found = detect(names, None, vrm_humanoid=humanoid)
    assert found == expect("Bone.002", "Bone.003", "Bone.004", "Sh.L", "Ua.L", "La.L", "Sh.R",
                           "Ua.R", "La.R")
    # upperChest is preferred for the chest-level slot when the map has it.
    humanoid["UpperChest"] = "Bone.003"
    humanoid["neck"] = "Bone.004"
    assert detect(names, None, vrm_humanoid=humanoid)["spine"] == "Bone.003"


def test_missing_bones_are_none_and_listed():
    parents = {n: p for n, p in MIXAMO.items() if "Right" not in n}
    found = detect(list(parents), parents)
    assert bone_map.missing_slots(found) == ["clavicle.R", "upper_arm.R", "forearm.R"]
    assert detect([]) == dict.fromkeys(SLOTS)


@pytest.mark.parametrize("name, side, core, index, kind", [
    ("mixamorig:LeftForeArm", "L", "forearm", None, ""),
    ("mixamorig1:Spine2", None, "spine", 2, ""),
    ("DEF-upper_arm.L.001", "L", "upperarm", 1, "def"),
    ("ORG-spine.003", None, "spine", 3, "org"),
    ("spine_fk.003", None, "spine", 3, ""),
    ("upperarm_twist_01_l", "L", "upperarmtwist", 1, ""),
    ("CC_Base_L_UpperarmTwist01", "L", "upperarmtwist", 1, ""),
    ("CC_Base_NeckTwist01", None, "necktwist", 1, ""),
    ("lShldrBend", "L", "shldrbend", None, ""),
    ("lowerarm01.R", "R", "lowerarm", 1, ""),
    ("J_Bip_R_LowerArm", "R", "lowerarm", None, ""),
    ("Bip01 L UpperArm", "L", "upperarm", None, ""),
    ("left_collar", "L", "collar", None, ""),
    ("m_avg_L_Shoulder", "L", "shoulder", None, ""),
])
def test_parse_name(name, side, core, index, kind):
    p = parse_name(name)
    assert (p.side, p.core, p.index, p.kind) == (side, core, index, kind)


def test_validate_mapping_errors():
    with pytest.raises(S2AGInputError, match="unknown slot"):
        bone_map.validate_mapping({"tail": "Bone"})
    with pytest.raises(S2AGInputError, match="strings"):
        bone_map.validate_mapping({"head": 3})
    with pytest.raises(S2AGInputError, match="no bone"):
        bone_map.validate_mapping({"head": "Head"}, ["Neck"])
    assert bone_map.validate_mapping({"head": ""})["head"] is None


def test_presets_round_trip_and_refuse_to_overwrite(tmp_path):
    mapping = CASES["ue5"][1]
    path = bone_map.save_preset(tmp_path / "ue5.json", mapping, "Manny")
    assert bone_map.load_preset(path) == mapping
    data = json.loads(path.read_text())
    assert data["rig"] == "Manny" and data["format"] == "s2ag-bone-map"
    before = path.read_bytes()
    with pytest.raises(S2AGInputError, match="already exists"):
        bone_map.save_preset(path, expect(*[None] * 9), "other")
    assert path.read_bytes() == before
    bone_map.save_preset(path, expect(*[None] * 9), "other", overwrite=True)
    assert bone_map.load_preset(path) == dict.fromkeys(SLOTS)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ue5.json"]   # no temp files left
    with pytest.raises(S2AGInputError, match="does not exist"):
        bone_map.save_preset(tmp_path / "no" / "x.json", mapping, "r")


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ('["a"]', "not an S2AG bone-map preset"),
    ('{"format": "s2ag-bone-map", "version": 9, "slots": {}}', "version"),
    ('{"format": "s2ag-bone-map", "version": 1, "slots": {"tail": "x"}}', "unknown slot"),
    ('{"format": "s2ag-bone-map", "version": 1, "slots": {"head": ["x"]}}', "strings"),
    ('{"format": "s2ag-bone-map", "version": 1}', "no .slots."),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
])
def test_load_preset_rejects_bad_files(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(S2AGInputError, match=message):
        bone_map.load_preset(path)
    with pytest.raises(S2AGInputError, match="does not exist"):
        bone_map.load_preset(tmp_path / "missing.json")

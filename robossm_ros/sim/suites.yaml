# Task suites of robossm_ros: exact LIBERO task names and the train / test split.
#
# ICIL is judged on tasks the policy never trained on: a model trains on a suite's `train` tasks and
# is evaluated on its `test` tasks, prompted with demonstrations of the test task. Test tasks are
# disjoint from the training tasks; each says why it was held out. Where we could not read the
# paper's exact task lists, the held-out tasks were picked so that each asks for something the
# training tasks never show (an object never picked, a target never used), while the skill itself
# (grasp, carry, place; pull, push) is covered in training.
#
# Per suite: `benchmark` is the LIBERO benchmark the tasks come from; `max_steps` the episode
# limit at 20 Hz used by the LIBERO community for that benchmark; `partial_credit` scores an
# episode by the fraction of its goal predicates that hold (0.5 per object placed for the
# two-object LIBERO-Long tasks) instead of all-or-nothing; `train_suite` names the suite whose
# training tasks serve a suite that has none of its own.
version: 1
suites:
  libero_object:
    benchmark: libero_object
    max_steps: 280
    description: >-
      LIBERO-Object: pick one grocery item off the floor and place it in the basket; the same
      layout of seven items per scene, the target item changes.
    train:
      - pick_up_the_alphabet_soup_and_place_it_in_the_basket
      - pick_up_the_salad_dressing_and_place_it_in_the_basket
      - pick_up_the_bbq_sauce_and_place_it_in_the_basket
      - pick_up_the_ketchup_and_place_it_in_the_basket
      - pick_up_the_butter_and_place_it_in_the_basket
      - pick_up_the_milk_and_place_it_in_the_basket
      - pick_up_the_chocolate_pudding_and_place_it_in_the_basket
      - pick_up_the_orange_juice_and_place_it_in_the_basket
    test:
      - task: pick_up_the_cream_cheese_and_place_it_in_the_basket
        why: >-
          The cream cheese is never the object to pick in training (it only stands by as a
          distractor); it is a flat box like the butter and pudding, so the grasp is learnable.
      - task: pick_up_the_tomato_sauce_and_place_it_in_the_basket
        why: >-
          The tomato sauce is never picked in training; it is a bottle like the ketchup, BBQ sauce
          and salad dressing, so the policy must tell it apart from look-alikes by the prompt.


  libero_object_ambiguous:
    benchmark: libero_object
    max_steps: 280
    description: >-
      LIBERO-Object's 8 training scenes, each with every item but the two test targets (cream
      cheese, tomato sauce) as a target of its own: 39 tasks, 4-6 per scene, sharing the scene's
      init states (robossm_ros/sim/scene_tasks.py; BDDL files in sim/bddl/libero_object/). Tasks that
      start from the same observation differ only in what the prompt shows, so training on them
      rewards reading the prompt. The two test tasks and their scenes stay out of training, as in
      libero_object.
    train: &object_scene_tasks
      - pick_up_the_alphabet_soup_and_place_it_in_the_basket
      - OBJECT_SCENE_ALPHABET_SOUP_pick_up_the_salad_dressing_and_place_it_in_the_basket
      - OBJECT_SCENE_ALPHABET_SOUP_pick_up_the_milk_and_place_it_in_the_basket
      - OBJECT_SCENE_ALPHABET_SOUP_pick_up_the_butter_and_place_it_in_the_basket
      - pick_up_the_salad_dressing_and_place_it_in_the_basket
      - OBJECT_SCENE_SALAD_DRESSING_pick_up_the_ketchup_and_place_it_in_the_basket
      - OBJECT_SCENE_SALAD_DRESSING_pick_up_the_alphabet_soup_and_place_it_in_the_basket
      - OBJECT_SCENE_SALAD_DRESSING_pick_up_the_milk_and_place_it_in_the_basket
      - pick_up_the_bbq_sauce_and_place_it_in_the_basket
      - OBJECT_SCENE_BBQ_SAUCE_pick_up_the_chocolate_pudding_and_place_it_in_the_basket
      - OBJECT_SCENE_BBQ_SAUCE_pick_up_the_ketchup_and_place_it_in_the_basket
      - OBJECT_SCENE_BBQ_SAUCE_pick_up_the_salad_dressing_and_place_it_in_the_basket
      - OBJECT_SCENE_BBQ_SAUCE_pick_up_the_alphabet_soup_and_place_it_in_the_basket
      - pick_up_the_ketchup_and_place_it_in_the_basket
      - OBJECT_SCENE_KETCHUP_pick_up_the_bbq_sauce_and_place_it_in_the_basket
      - OBJECT_SCENE_KETCHUP_pick_up_the_salad_dressing_and_place_it_in_the_basket
      - OBJECT_SCENE_KETCHUP_pick_up_the_alphabet_soup_and_place_it_in_the_basket
      - OBJECT_SCENE_KETCHUP_pick_up_the_milk_and_place_it_in_the_basket
      - pick_up_the_butter_and_place_it_in_the_basket
      - OBJECT_SCENE_BUTTER_pick_up_the_orange_juice_and_place_it_in_the_basket
      - OBJECT_SCENE_BUTTER_pick_up_the_chocolate_pudding_and_place_it_in_the_basket
      - OBJECT_SCENE_BUTTER_pick_up_the_bbq_sauce_and_place_it_in_the_basket
      - OBJECT_SCENE_BUTTER_pick_up_the_ketchup_and_place_it_in_the_basket
      - pick_up_the_milk_and_place_it_in_the_basket
      - OBJECT_SCENE_MILK_pick_up_the_butter_and_place_it_in_the_basket
      - OBJECT_SCENE_MILK_pick_up_the_orange_juice_and_place_it_in_the_basket
      - OBJECT_SCENE_MILK_pick_up_the_chocolate_pudding_and_place_it_in_the_basket
      - pick_up_the_chocolate_pudding_and_place_it_in_the_basket
      - OBJECT_SCENE_CHOCOLATE_PUDDING_pick_up_the_orange_juice_and_place_it_in_the_basket
      - OBJECT_SCENE_CHOCOLATE_PUDDING_pick_up_the_bbq_sauce_and_place_it_in_the_basket
      - OBJECT_SCENE_CHOCOLATE_PUDDING_pick_up_the_ketchup_and_place_it_in_the_basket
      - OBJECT_SCENE_CHOCOLATE_PUDDING_pick_up_the_salad_dressing_and_place_it_in_the_basket
      - OBJECT_SCENE_CHOCOLATE_PUDDING_pick_up_the_alphabet_soup_and_place_it_in_the_basket
      - pick_up_the_orange_juice_and_place_it_in_the_basket
      - OBJECT_SCENE_ORANGE_JUICE_pick_up_the_butter_and_place_it_in_the_basket
      - OBJECT_SCENE_ORANGE_JUICE_pick_up_the_chocolate_pudding_and_place_it_in_the_basket
      - OBJECT_SCENE_ORANGE_JUICE_pick_up_the_bbq_sauce_and_place_it_in_the_basket
      - OBJECT_SCENE_ORANGE_JUICE_pick_up_the_ketchup_and_place_it_in_the_basket
      - OBJECT_SCENE_ORANGE_JUICE_pick_up_the_salad_dressing_and_place_it_in_the_basket
    test:
      - task: pick_up_the_cream_cheese_and_place_it_in_the_basket
        why: >-
          As in libero_object: the cream cheese is never a target in training and its scene is
          never a training scene.
      - task: pick_up_the_tomato_sauce_and_place_it_in_the_basket
        why: >-
          As in libero_object: the tomato sauce is never a target in training and its scene is
          never a training scene.

  libero_object_layouts:
    benchmark: libero_object
    max_steps: 280
    description: >-
      libero_object_ambiguous's 39 tasks, each also in 4 more layouts of its scene (195 tasks): the
      same items and regions, the items dealt to other places (robossm_ros/sim/scene_tasks.py,
      layout_permutation). In the shipped layout every item always stands in the same place, so a
      policy may learn where each item is and read only which one from the prompt; across layouts
      only the prompt says where. Layouts have no LIBERO init states: their demos come from sampled
      scenes. The same two unseen tasks, in their own scenes.
    train: *object_scene_tasks
    layouts: 4
    test:
      - task: pick_up_the_cream_cheese_and_place_it_in_the_basket
        why: >-
          As in libero_object: the cream cheese is never a target in training and its scene is
          never a training scene.
      - task: pick_up_the_tomato_sauce_and_place_it_in_the_basket
        why: >-
          As in libero_object: the tomato sauce is never a target in training and its scene is
          never a training scene.

  kitchen:
    benchmark: libero_90
    max_steps: 400
    description: >-
      LIBERO-90 kitchen scenes, the drawer (and microwave door) open / close tasks of the wooden
      and the white cabinet, alone or combined with putting something in or on the cabinet.
      LIBERO-90's "open the bottom drawer" (scene 1) and "open the microwave" (scene 7) are left
      out: the scripted expert cannot do them reliably (see the README's expert table).
    train:
      - KITCHEN_SCENE1_open_the_top_drawer_of_the_cabinet
      - KITCHEN_SCENE2_open_the_top_drawer_of_the_cabinet
      - KITCHEN_SCENE10_close_the_top_drawer_of_the_cabinet
      - KITCHEN_SCENE5_close_the_top_drawer_of_the_cabinet
      - KITCHEN_SCENE4_close_the_bottom_drawer_of_the_cabinet
      - KITCHEN_SCENE6_close_the_microwave
      - KITCHEN_SCENE10_close_the_top_drawer_of_the_cabinet_and_put_the_black_bowl_on_top_of_it
      - KITCHEN_SCENE10_put_the_butter_at_the_back_in_the_top_drawer_of_the_cabinet_and_close_it
    test:
      - task: KITCHEN_SCENE4_close_the_bottom_drawer_of_the_cabinet_and_open_the_top_drawer
        why: >-
          Two articulations in one episode (close one drawer, then open another), a sequence no
          training task contains; each half is seen on its own in training.
      - task: KITCHEN_SCENE10_put_the_butter_at_the_front_in_the_top_drawer_of_the_cabinet_and_close_it
        why: >-
          Same scene and instruction pattern as the "butter at the back" training task, but the
          other of the two identical butters: only the prompt shows which one to take.

  study:
    benchmark: libero_90
    max_steps: 400
    description: >-
      LIBERO-90 study scenes: pick up the black book and stand it in one compartment of the desk
      caddy.
    train:
      - STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_front_compartment_of_the_caddy
      - STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_left_compartment_of_the_caddy
      - STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_right_compartment_of_the_caddy
      - STUDY_SCENE2_pick_up_the_book_and_place_it_in_the_front_compartment_of_the_caddy
      - STUDY_SCENE2_pick_up_the_book_and_place_it_in_the_left_compartment_of_the_caddy
      - STUDY_SCENE2_pick_up_the_book_and_place_it_in_the_right_compartment_of_the_caddy
      - STUDY_SCENE3_pick_up_the_book_and_place_it_in_the_front_compartment_of_the_caddy
      - STUDY_SCENE3_pick_up_the_book_and_place_it_in_the_right_compartment_of_the_caddy
    test:
      - task: STUDY_SCENE2_pick_up_the_book_and_place_it_in_the_back_compartment_of_the_caddy
        why: >-
          The back compartment is never a target in training; only the prompt says which of the
          four compartments is wanted.
      - task: STUDY_SCENE3_pick_up_the_book_and_place_it_in_the_left_compartment_of_the_caddy
        why: >-
          The left compartment in scene 3's layout (caddy and mugs placed differently from scenes
          1 and 2) is a scene / target pair never seen in training.

  living_room:
    benchmark: libero_90
    max_steps: 400
    description: >-
      LIBERO-90 living-room scenes 1-4: pick one grocery item off the table and put it in the
      basket (scenes 1, 2) or the wooden tray (scenes 3, 4).
    train:
      - LIVING_ROOM_SCENE1_pick_up_the_alphabet_soup_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE1_pick_up_the_cream_cheese_box_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE1_pick_up_the_ketchup_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE1_pick_up_the_tomato_sauce_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE2_pick_up_the_alphabet_soup_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE2_pick_up_the_butter_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE2_pick_up_the_orange_juice_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE2_pick_up_the_tomato_sauce_and_put_it_in_the_basket
      - LIVING_ROOM_SCENE3_pick_up_the_alphabet_soup_and_put_it_in_the_tray
      - LIVING_ROOM_SCENE3_pick_up_the_butter_and_put_it_in_the_tray
      - LIVING_ROOM_SCENE3_pick_up_the_cream_cheese_and_put_it_in_the_tray
      - LIVING_ROOM_SCENE3_pick_up_the_ketchup_and_put_it_in_the_tray
      - LIVING_ROOM_SCENE3_pick_up_the_tomato_sauce_and_put_it_in_the_tray
      - LIVING_ROOM_SCENE4_pick_up_the_chocolate_pudding_and_put_it_in_the_tray
    test:
      - task: LIVING_ROOM_SCENE2_pick_up_the_milk_and_put_it_in_the_basket
        why: >-
          The milk carton is never picked in any training task (it stands in scene 2 as a
          distractor); the basket target is familiar.
      - task: LIVING_ROOM_SCENE4_pick_up_the_salad_dressing_and_put_it_in_the_tray
        why: >-
          The salad dressing is never picked in training, in scene 4 beside two bowls and the
          chocolate pudding; the tray target is familiar.

  libero_long:
    benchmark: libero_10
    max_steps: 520
    partial_credit: true
    train_suite: living_room
    description: >-
      LIBERO-Long (LIBERO-10), the living-room 'put both ... in the basket' tasks: two objects in
      sequence, long-horizon evaluation of policies trained on the living-room suite, scored with
      partial credit (0.5 per object in the basket).
    train: []
    test:
      - task: LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket
        why: >-
          Two pick-and-place sub-tasks chained in one episode (about twice the training length);
          each object-to-basket half is a living-room training task on its own.
      - task: LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket
        why: >-
          Two flat boxes in sequence; the cream cheese is never picked in scene 2 during
          training, the butter is.
      - task: LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket
        why: >-
          Chains two scene-1 training tasks (soup, cream cheese) that training only shows apart.

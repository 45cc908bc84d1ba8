"""Labels in and out of the tools reviewers and trainers use: COCO JSON and Label Studio."""
